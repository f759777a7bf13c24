/* main_master_avr.c: the ATmega1284P hardware layer of the reference master firmware (16 MHz; SPEC 12.1).
 *
 * USART0: the radio, 8N1 at 50 kbaud (UBRR0 = 19, U2X0 = 0: exact), a receive interrupt per character that stamps it
 * with Timer1; USART1: the host line, 8N1 at 500 kbaud (UBRR1 = 1, U2X1 = 0: exact, SPEC 12.2), both directions by
 * interrupt through queues. Timer1 free-runs at F_CPU (62.5 ns ticks, extended to 32 bits by its overflow interrupt)
 * and its compare A sends each sync frame at its deadline: the interrupt spins to one bit before the deadline,
 * rewrites UBRR0L (the USART's bit clock restarts, so the start bit leaves exactly one bit later: ATmega1284P
 * datasheet, USART chapter, "Baud Rate Generator"), loads the first two characters and keys the transmitter up
 * LEGNET_TX_KEYUP_NS before the start bit (as the slave does, SPEC 5.3); compare B keys it down after the last stop
 * bit and switches the receiver back on (a half-duplex radio does not hear itself, SPEC 10). All
 * protocol logic is in master_core.c; this file runs its main loop: radio characters in, the cycle closed after its
 * collect time, the next sync prepared right after, host bytes both ways. The key is PD4, as on the slave board.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>

#include "master_core.h"

#define RADIO_UBRR (F_CPU / (16UL * LEGNET_BAUD) - 1)
#if F_CPU / (16UL * (RADIO_UBRR + 1)) != LEGNET_BAUD
#error "UBRR0 does not give the protocol's baud rate exactly at this F_CPU"
#endif
#ifndef LGM_HOST_BAUD
#define LGM_HOST_BAUD 500000UL /* SPEC 12.2 */
#endif
#define HOST_UBRR (F_CPU / (16UL * LGM_HOST_BAUD) - 1)
#if F_CPU / (16UL * (HOST_UBRR + 1)) != LGM_HOST_BAUD
#error "UBRR1 does not give the host line's baud rate exactly at this F_CPU"
#endif
#ifndef LGM_NETWORK_ID
#define LGM_NETWORK_ID LEGNET_NETWORK_ID /* the network this master runs ([protocol] network_id, SPEC 4.5) */
#endif

#define KEY_PORT PORTD
#define KEY_DDR DDRD
#define KEY_BIT PD4
#define BIT_TICKS (F_CPU / LEGNET_BAUD)
/* from the start bit's falling edge to the receive interrupt's TCNT1 read: the receiver raises RXC at its stop-bit
 * vote, 9.5625 bits after the edge (sample 10 of the stop bit's 16, datasheet), plus the interrupt's entry */
#ifndef LGM_RX_STAMP_TICKS
#define LGM_RX_STAMP_TICKS (153UL * BIT_TICKS / 16 + 40)
#endif
#define PREPARE_LEAD_TICKS LGM_TICKS(300000UL) /* the sync is prepared and armed at least this long before its deadline */
#define ARM_TICKS (BIT_TICKS + 200) /* compare A fires this long before the start bit (the interrupt's entry and spin) */
#define COLLECT_MARGIN_TICKS LGM_TICKS(20000UL) /* after the collect time: the last character's interrupt has run */

static struct lgm_master master;
static volatile uint16_t timer_high;
static uint8_t reset_cause __attribute__((section(".noinit")));

void lgm_early_init(void) __attribute__((naked, used, section(".init3")));
void lgm_early_init(void)
{
    reset_cause = MCUSR; /* bit 0 power-on, 1 external, 2 brown-out, 3 watchdog: the HELLO's RESET_CAUSE (SPEC 12.4) */
    MCUSR = 0;
    wdt_disable();
}

/* ---- time ---- */
static inline lgm_ticks_t now_ticks(void) /* interrupts disabled */
{
    uint16_t lo = TCNT1;
    uint16_t hi = timer_high;
    if ((TIFR1 & _BV(TOV1)) && lo < 0x8000)
        hi++;
    return ((lgm_ticks_t)hi << 16) | lo;
}

static lgm_ticks_t now(void)
{
    uint8_t sreg = SREG;
    cli();
    lgm_ticks_t t = now_ticks();
    SREG = sreg;
    return t;
}

ISR(TIMER1_OVF_vect) { timer_high++; }

/* ---- the radio ---- */
#define RXQ 32 /* a cycle brings at most 11 characters */
static volatile struct { uint8_t byte, fe; lgm_ticks_t t; } rxq[RXQ];
static volatile uint8_t rx_head, rx_tail, rx_lost;

ISR(USART0_RX_vect)
{
    lgm_ticks_t t = now_ticks();
    uint8_t st = UCSR0A;
    uint8_t b = UDR0;
    uint8_t h = rx_head, next = (uint8_t)((h + 1) % RXQ);
    if (next == rx_tail) {
        rx_lost++;
        return;
    }
    rxq[h].byte = b;
    rxq[h].fe = (st & _BV(FE0)) ? 1 : 0;
    rxq[h].t = t - LGM_RX_STAMP_TICKS;
    rx_head = next;
}

/* the prepared sync: sent by compare A at `start` (TCNT1 of its first start bit); `sent` tells the main loop */
static uint8_t sync_buf[LEGNET_SYNC_CHARS], sync_len;
static volatile uint8_t sync_armed, sync_sent, tx_index;
static volatile lgm_ticks_t sync_start, sync_t_sent;

ISR(TIMER1_COMPA_vect)
{
    uint16_t start = (uint16_t)sync_start;
    if (!sync_armed || (int16_t)(TCNT1 - (uint16_t)OCR1A) < -8)
        return; /* a match from before this sync was armed (OCF1A is never cleared by hand: simavr 1.6 clears every
                 * Timer1 flag on a TIFR1 write, TOV1 too, and the lost overflow would set the clock back 4 ms) */
    if ((int16_t)(TCNT1 - start) > -(int16_t)(BIT_TICKS + 8)) {
        /* late: send at once from here (measured, SPEC 8.1) */
        start = (uint16_t)(TCNT1 + BIT_TICKS + 8);
    }
    UCSR0B &= ~(_BV(RXEN0) | _BV(RXCIE0)); /* deaf while transmitting */
    uint16_t restart = (uint16_t)(start - BIT_TICKS);
    while ((int16_t)(TCNT1 - restart) < 0)
        ;
    UBRR0L = (uint8_t)RADIO_UBRR; /* the bit clock restarts: the start bit one bit from now */
    for (tx_index = 0; tx_index < 2; tx_index++) { /* the first moves on to the shift register, the buffer holds one more */
        while (!(UCSR0A & _BV(UDRE0)))
            ;
        UDR0 = sync_buf[tx_index];
    } /* the rest from the data-register-empty interrupt, back to back (SPEC 3.1) */
    uint16_t key = (uint16_t)(start - LGM_TICKS(LEGNET_TX_KEYUP_NS) - 32);
    while ((int16_t)(TCNT1 - key) < 0)
        ;
    KEY_PORT |= _BV(KEY_BIT);
    UCSR0B |= _BV(UDRIE0);
    /* key down after the last stop bit, by the clock (not by TXC0: its time is the transmitter's, not the line's) */
    OCR1B = (uint16_t)(start + sync_len * LGM_TICKS(LEGNET_CHAR_NS) + 32);
    TIMSK1 |= _BV(OCIE1B);
    sync_t_sent = sync_start + (uint16_t)(start - (uint16_t)sync_start); /* later than planned if this ran late */
    sync_armed = 0;
    sync_sent = 1;
    TIMSK1 &= ~_BV(OCIE1A);
}

ISR(USART0_UDRE_vect)
{
    if (tx_index < sync_len) {
        UDR0 = sync_buf[tx_index++];
        return;
    }
    UCSR0B &= ~_BV(UDRIE0);
}

ISR(TIMER1_COMPB_vect)
{
    if ((int16_t)(TCNT1 - (uint16_t)OCR1B) < -8)
        return; /* a match of a timer wrap ago, flagged while disabled (after a skipped cycle): not this frame's end */
    KEY_PORT &= ~_BV(KEY_BIT); /* after the last stop bit (SPEC 5.3) */
    UCSR0B |= _BV(RXEN0) | _BV(RXCIE0); /* listening again for the replies */
    TIMSK1 &= ~_BV(OCIE1B);
}

/* ---- the host line ---- */
#define HRXQ 64
static volatile uint8_t hrxq[HRXQ];
static volatile uint8_t hrx_head, hrx_tail, hrx_lost;

ISR(USART1_RX_vect)
{
    uint8_t b = UDR1;
    uint8_t h = hrx_head, next = (uint8_t)((h + 1) % HRXQ);
    if (next == hrx_tail) {
        hrx_lost++;
        return;
    }
    hrxq[h] = b;
    hrx_head = next;
}

ISR(USART1_UDRE_vect)
{
    uint8_t b;
    if (lgm_host_pop(&master, &b))
        UDR1 = b;
    else
        UCSR1B &= ~_BV(UDRIE1);
}

/* the core's transmit ring is written by the main loop and read by USART1_UDRE_vect: that interrupt is masked while a
 * core call that may write the ring runs (its 16-bit indices are not read or written atomically otherwise) */
static inline void host_lock(void) { UCSR1B &= ~_BV(UDRIE1); }
static inline void host_unlock(void)
{
    if (lgm_host_pending(&master))
        UCSR1B |= _BV(UDRIE1);
}

static void take_radio(void)
{
    while (rx_tail != rx_head) {
        uint8_t t = rx_tail;
        lgm_rx_char(&master, rxq[t].byte, rxq[t].fe, rxq[t].t);
        rx_tail = (uint8_t)((t + 1) % RXQ);
    }
    if (rx_lost) {
        cli();
        uint8_t n = rx_lost;
        rx_lost = 0;
        sei();
        lgm_radio_lost(&master, n);
    }
}

int main(void)
{
    KEY_DDR |= _BV(KEY_BIT);
    KEY_PORT &= ~_BV(KEY_BIT);
    TCCR1A = 0;
    TCCR1B = _BV(CS10); /* Timer1 at F_CPU */
    TIMSK1 = _BV(TOIE1);
    UCSR0A = 0;
    UBRR0H = (uint8_t)(RADIO_UBRR >> 8);
    UBRR0L = (uint8_t)RADIO_UBRR;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR1A = 0;
    UBRR1H = (uint8_t)(HOST_UBRR >> 8);
    UBRR1L = (uint8_t)HOST_UBRR;
    UCSR1C = _BV(UCSZ11) | _BV(UCSZ10);
    UCSR1B = _BV(RXEN1) | _BV(TXEN1) | _BV(RXCIE1);
    sei();
    host_lock();
    lgm_init(&master, LGM_NETWORK_ID, now() + LGM_TICKS(5000000UL), reset_cause); /* after lgm_init has run (1.3 ms) */
    host_unlock();
    wdt_enable(WDTO_30MS); /* a main loop stuck for 9 cycles resets the master; the host sees its HELLO (SPEC 12.6) */
    for (;;) {
        wdt_reset();
        take_radio();
        lgm_ticks_t t = now();
        if (sync_sent) {
            sync_sent = 0;
            lgm_sync_sent(&master, sync_t_sent);
        }
        if (lgm_is_open(&master) && !sync_armed && (int32_t)(t - (lgm_collect_at(&master) + COLLECT_MARGIN_TICKS)) >= 0) {
            take_radio();
            host_lock();
            lgm_close_cycle(&master);
            host_unlock();
        }
        if (!lgm_is_open(&master) && !sync_armed) {
            lgm_ticks_t due = lgm_next_deadline(&master);
            int32_t ahead = (int32_t)(due - t);
            if (ahead < (int32_t)PREPARE_LEAD_TICKS) {
                /* prepared on its deadline; if that has passed by more than the slack, an overrun (SPEC 8.1) */
                lgm_ticks_t at = ahead < (int32_t)(ARM_TICKS + 64) ? t + ARM_TICKS + 64 : due;
                host_lock();
                uint8_t n = lgm_sync_frame(&master, at, sync_buf);
                host_unlock();
                if (n) {
                    sync_len = n;
                    sync_start = at;
                    cli();
                    /* interrupts (the host line's) may have run since `t`: a compare already passed would wait a
                     * whole timer wrap, so one that is due sends at once (the interrupt measures how late) */
                    uint16_t fire = (uint16_t)(at - ARM_TICKS);
                    if ((int16_t)(fire - TCNT1) < 16)
                        fire = (uint16_t)(TCNT1 + 16);
                    OCR1A = fire;
                    sync_armed = 1;
                    TIMSK1 |= _BV(OCIE1A);
                    sei();
                }
            }
        }
        while (hrx_tail != hrx_head) {
            uint8_t i = hrx_tail;
            host_lock();
            lgm_host_rx(&master, hrxq[i]);
            host_unlock();
            hrx_tail = (uint8_t)((i + 1) % HRXQ);
        }
        if (hrx_lost) {
            cli();
            uint8_t lost = hrx_lost;
            hrx_lost = 0;
            sei();
            lgm_host_lost(&master, lost);
        }
    }
}
