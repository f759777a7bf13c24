/* main_avr.c: the ATmega328P hardware layer of the reference slave firmware (16 MHz).
 *
 * USART0 at 50 kbaud (UBRR0 = 19, U2X0 = 0: exact), receive interrupt per character; Timer1 free-running at F_CPU
 * (62.5 ns ticks, extended to 32 bits by its overflow interrupt) times everything; the ADC converts ADC0, started in
 * the receive interrupt of the SYNC character (the sampling instant, SPEC 5.2); one Timer1 compare channel sends the
 * cycle's replies in their slots and switches the receiver back on (SPEC 5.3-5.6); identity and calibration are kept
 * in EEPROM as two CRC-checked copies of one record, written by interrupt so a register write never blocks a cycle. All protocol logic is in
 * slave_core.c. The CPU sleeps (idle mode) between interrupts and never disables interrupts around sleep (simavr 1.6
 * stops a core that sleeps with interrupts off).
 */
#include <avr/eeprom.h>
#include <avr/fuse.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/crc16.h>

#include "slave_core.h"

_Static_assert(LG_SHOT_TICKS * LG_SHOT_PRESCALE == LG_TICKS(LEGNET_TX_KEYUP_NS) + 2 * LG_KEY_MARGIN_TICKS
               + LEGNET_REPLY_SYMBOLS * LG_TICKS(LEGNET_CHAR_NS), "the key's pulse is not a whole number of Timer0 ticks");
_Static_assert(LG_SHOT_TICKS * LG_SHOT_PRESCALE < LG_TICKS(LEGNET_CHAR_NS + LEGNET_GUARD_NS) && LG_SHOT_OCR > LG_SHOT_ARM_TICKS,
               "the key's one-shot must end within one slot");

#if LG_BAUD_ACTUAL != LEGNET_BAUD
#error "UBRR does not give the protocol's baud rate exactly at this F_CPU"
#endif

/* The fuses this firmware needs, in the ELF's .fuse section (avrdude -U lfuse/hfuse/efuse from it, docs/hil.md):
 * low 0xFF: full-swing crystal oscillator, slowest start-up (16 MHz crystal on an Uno); high 0xDE: SPI programming on,
 * watchdog not forced on, EEPROM not kept over a chip erase, a 256-word (512-byte) boot section with the reset vector
 * in it (the Uno's bootloader, as shipped);
 * extended 0xFC: brown-out detection at 4.3 V (BODLEVEL = 100). The Uno ships with 2.7 V (0xFD), below what 16 MHz
 * needs (the datasheet's speed grades: 16 MHz from 3.78 V; 20 MHz at 4.5 V): under 4.3 V the chip is held in reset
 * rather than run out of its safe area, and each such reset is counted (RESETS). */
FUSES = {
    .low = 0xFF,
    .high = 0xDE,
    .extended = 0xFC,
};

static struct lg_slave slave;
static volatile uint16_t timer_high; /* Timer1 overflows: bits 16..31 of the tick count */

/* ---- resets: the cause, read before anything else; counters that survive every reset but a power-on ---- */
static uint8_t reset_cause __attribute__((section(".noinit")));
static uint8_t watchdog_resets __attribute__((section(".noinit")));
static uint8_t brownout_resets __attribute__((section(".noinit")));
#ifdef LG_FAULT_HANG_ONCE
static uint8_t hung __attribute__((section(".noinit")));
#endif

extern uint8_t __heap_start; /* the linker's: the first byte after .data, .bss and .noinit */
void lg_early_init(void) __attribute__((naked, used, section(".init3")));
void lg_early_init(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable(); /* after a watchdog reset the watchdog stays on at its shortest period: off until main arms it */
    /* paint the free RAM, so the stack's high-water mark can be read from it (tests/test_avr_firmware.py) */
    for (uint8_t *p = &__heap_start; p < (uint8_t *)(RAMEND - 16); p++)
        *p = LG_STACK_PAINT;
}

/* the counters' check: a reset whose cause is not seen (Optiboot 4.4 clears MCUSR before it starts the firmware, so
 * behind it even a power-on shows no PORF) keeps the counters only if they still match it; power-up RAM rarely does */
static uint8_t resets_check __attribute__((section(".noinit")));

static void count_reset(void)
{
    if ((reset_cause & _BV(PORF)) || resets_check != (uint8_t)~(watchdog_resets ^ brownout_resets)) {
        watchdog_resets = 0; /* power-on: the counters hold whatever the RAM came up with */
        brownout_resets = 0;
#ifdef LG_FAULT_HANG_ONCE
        hung = 0;
#endif
    }
    if (!(reset_cause & _BV(PORF))) {
        if ((reset_cause & _BV(WDRF)) && watchdog_resets < 255)
            watchdog_resets++;
        if ((reset_cause & _BV(BORF)) && brownout_resets < 255)
            brownout_resets++;
    }
    resets_check = (uint8_t)~(watchdog_resets ^ brownout_resets);
}

/* ---- time ---- */
static inline lg_ticks_t now_ticks(void) /* interrupts disabled */
{
    uint16_t lo = TCNT1;
    uint16_t hi = timer_high;
    if ((TIFR1 & _BV(TOV1)) && lo < 0x8000)
        hi++; /* overflowed after the ISR last ran */
    return ((lg_ticks_t)hi << 16) | lo;
}

ISR(TIMER1_OVF_vect) { timer_high++; }

/* the key's one-shot (board.h): armed here, the key rises LG_SHOT_ARM_TICKS Timer0 ticks later and drops by itself */
static inline void key_shot(void)
{
    GTCCR = _BV(PSRSYNC); /* Timer0's prescaler restarts: its ticks fall 4 us, 8 us, ... from here */
    TCNT0 = (uint8_t)(LG_SHOT_OCR - LG_SHOT_ARM_TICKS);
}

#ifdef LG_FAULT_HANG_ONCE
/* planted: the slot timer's interrupt hangs (interrupts off) with the key up, in its 200th-odd reply after power-on,
 * once (the one-shot's and the watchdog's test: the flag lives in .noinit, which a watchdog reset keeps) */
static void maybe_hang(void)
{
    if (!hung && slave.replies >= 200) {
        hung = 1;
        cli();
        for (;;)
            ; /* the key is up: only its one-shot (and then the watchdog) can end it */
    }
}
#endif

/* ---- the cycle's events on Timer1 compare A ----
 * On silicon the USART shifts a start bit out on the next edge of its bit clock after UDR0 is loaded, a clock that
 * free-runs from the baud-rate prescaler, so a character leaves up to one bit (20 us) after the write (ATmega328P
 * datasheet, USART0). A write to UBRR0L restarts the prescaler (same chapter): the transmission's interrupt spins on
 * TCNT1 to arm the key's one-shot (board.h) LG_SHOT_ARM_TICKS before the key-up, LEGNET_TX_KEYUP_NS (and a little)
 * before the start bit (SPEC 5.3: it settles with the line at mark, SPEC 1.5), spins on to one bit before the slot's
 * first start bit, rewrites UBRR0L (its edges now fall one bit, two bits, ... from here: the start bit at the slot
 * time) and loads UDR0; the one-shot drops the key after the last stop bit by itself. The receiver is off meanwhile
 * (SPEC 5.6), so the restarted prescaler costs it nothing. */
enum { EV_TX = 0, EV_RX_ON = 2 };
#define LG_SHOT_LEAD_CYCLES (LG_TICKS(LEGNET_TX_KEYUP_NS) + LG_KEY_MARGIN_TICKS + LG_SHOT_ARM_TICKS * LG_SHOT_PRESCALE + LG_TX_SHOT_CYCLES)
struct event {
    uint16_t at;    /* TCNT1 value the compare fires at */
    uint16_t start; /* EV_TX: TCNT1 value of the first start bit */
    uint8_t kind, len;
    uint8_t data[LEGNET_REPLY_SYMBOLS > 1 ? LEGNET_REPLY_SYMBOLS : 1];
};
static struct event events[5];
static volatile uint8_t n_events, next_event;

static void arm_next(void);

static inline void fire(const struct event *e)
{
    if (e->kind == EV_TX) {
        uint16_t start = e->start; /* TCNT1 of the first start bit on air */
#ifdef LG_FAULT_KEY_LATE
        uint16_t arm = (uint16_t)(start - LG_TICKS(4000) - LG_SHOT_ARM_TICKS * LG_SHOT_PRESCALE - LG_TX_SHOT_CYCLES); /* planted: 4 us, not 12 */
#else
        uint16_t arm = (uint16_t)(start - LG_SHOT_LEAD_CYCLES);
        while ((int16_t)(TCNT1 - arm) < 0)
            ;
        key_shot(); /* key up LG_SHOT_ARM_TICKS from now, down after the stop bit, whatever happens next */
#endif
#ifdef LG_FAULT_NO_BITCLOCK_RESTART
        uint16_t restart = (uint16_t)(start - LG_TX_UBRR_CYCLES); /* planted: UDR0 at the slot time, the clock as it is */
        while ((int16_t)(TCNT1 - restart) < 0)
            ;
#else
        uint16_t restart = (uint16_t)(start - LG_BIT_TICKS - LG_TX_UBRR_CYCLES);
        while ((int16_t)(TCNT1 - restart) < 0)
            ;
        UBRR0L = (uint8_t)LG_UBRR; /* the bit clock restarts: its first edge, the start bit, one bit from now */
#endif
        for (uint8_t i = 0; i < e->len; i++) {
            while (!(UCSR0A & _BV(UDRE0)))
                ; /* the buffer takes a character when it is empty (the first moves on to the idle shift register) */
            UDR0 = e->data[i]; /* the second character follows the first back to back (SPEC 3.1) */
        }
#ifdef LG_FAULT_HANG_ONCE
        maybe_hang();
#endif
#ifdef LG_FAULT_KEY_LATE
        while ((int16_t)(TCNT1 - arm) < 0)
            ;
        key_shot();
#endif
    } else {
        UCSR0B |= _BV(RXEN0) | _BV(RXCIE0); /* the cycle's replies are over: listen again (SPEC 5.6) */
    }
}

ISR(TIMER1_COMPA_vect)
{
    if ((int16_t)(TCNT1 - events[next_event].at) < -8)
        return; /* a match from before this event was armed (OCF1A is never cleared by hand, see arm_next) */
    fire(&events[next_event]);
    next_event++;
    arm_next();
}

static void arm_next(void)
{
    while (next_event < n_events) {
        uint16_t at = events[next_event].at;
        int16_t ahead = (int16_t)(at - TCNT1);
        if (ahead > 8) {
            /* no TIFR1 write to drop a stale OCF1A: simavr 1.6 clears every Timer1 flag on any TIFR1 write, TOV1
             * too, and the lost overflow would set the clock back 4 ms; the handler skips a stale match instead */
            OCR1A = at;
            TIMSK1 |= _BV(OCIE1A);
            return;
        }
        fire(&events[next_event]); /* due already (a tiny turnaround): now (SPEC 5.3, as the model does) */
        next_event++;
    }
    TIMSK1 &= ~_BV(OCIE1A);
}

static void arm_plan(const struct lg_plan *p)
{
    uint16_t latch = (uint16_t)p->latch;
    uint8_t n = 0;
    for (uint8_t i = 0; i < p->n_tx; i++) {
        uint16_t start = (uint16_t)(latch + p->tx[i].delay);
        struct event *e = &events[n++];
        e->kind = EV_TX;
        e->start = start;
        e->at = (uint16_t)(start - LG_SHOT_LEAD_CYCLES - LG_TX_ENTRY_CYCLES);
        e->len = p->tx[i].len;
        for (uint8_t k = 0; k < p->tx[i].len; k++)
            e->data[k] = p->tx[i].data[k];
    }
    events[n].kind = EV_RX_ON;
    events[n].at = (uint16_t)(latch + p->rx_on_delay);
    events[n].len = 0;
    n_events = (uint8_t)(n + 1);
    next_event = 0;
    arm_next();
}

/* ---- receiving ---- */
ISR(USART_RX_vect)
{
    lg_ticks_t t = now_ticks();
    uint8_t st = UCSR0A;
    uint8_t byte = UDR0;
    if (byte == LEGNET_SYNC && !(st & _BV(FE0)))
        ADCSRA |= _BV(ADSC); /* latch the gauge now: the SYNC's stop bit (SPEC 5.2); the core decides if it counts */
    t = t - LG_RX_ENTRY_CYCLES + LG_RXC_BEFORE_STOP_END_CYCLES; /* the stop bit's end */
    uint8_t fe = (st & (_BV(FE0) | _BV(DOR0))) != 0;
    if (lg_completes_answer(&slave, t)) {
        /* the MGMT character of an answered frame: slot 0's event is 40 us away, so the plan is armed first and the
         * rest runs preemptible (the receive interrupt is off with the receiver; the slot timer touches only its
         * events) */
        UCSR0B &= ~(_BV(RXEN0) | _BV(RXCIE0)); /* receiver off until the cycle's replies are over (SPEC 5.6) */
        arm_plan(&slave.plan);
        sei();
        lg_on_char(&slave, byte, fe, t); /* LG_RX_FRAME: the plan armed is its plan */
        lg_mgmt(&slave);
        return;
    }
    uint8_t ev = lg_on_char(&slave, byte, fe, t);
    if (ev == LG_RX_FRAME) { /* not reached: lg_completes_answer saw it coming */
        lg_mgmt(&slave);
    } else if (ev == LG_RX_IGNORED) {
        lg_mgmt(&slave); /* counts it; the receiver stays on (a foreign sync, or the lock not yet acquired) */
    }
}

#ifdef LG_FAULT_STALE_SAMPLE
ISR(ADC_vect) /* planted: the core gets the previous conversion, a cycle old */
{
    static uint16_t last = LG_BOARD_ADC_ZERO_CODE;
    lg_on_adc(&slave, last);
    last = ADC;
}
#else
ISR(ADC_vect) { lg_on_adc(&slave, ADC); }
#endif

/* ---- EEPROM: the record twice (board.h); a change written whole into the other copy, one byte per EE_READY
 * interrupt (3.4 ms each, about 0.2 s a record), never blocking a cycle ---- */
static uint8_t ee_img[LG_EE_SIZE];   /* the record as it is now (what lg_hal_persist changes) */
static uint8_t ee_snap[LG_EE_SIZE];  /* the record being written */
static uint8_t ee_current;           /* the copy ee_img was read from or last written to */
static volatile uint8_t ee_dirty, ee_pos = 0xff; /* ee_pos: the next byte of ee_snap to write; 0xff: idle */

static uint16_t ee_crc(const uint8_t *r)
{
    uint16_t crc = 0;
    for (uint8_t i = 0; i < LG_EE_CRC; i++)
        crc = _crc_xmodem_update(crc, r[i]);
    return crc;
}

static uint8_t ee_valid(const uint8_t *r)
{
    return r[LG_EE_MAGIC0] == 'L' && r[LG_EE_MAGIC1] == 'N' && r[LG_EE_VERSION] == LG_EE_LAYOUT
           && ee_crc(r) == (uint16_t)(r[LG_EE_CRC] | (uint16_t)r[LG_EE_CRC + 1] << 8);
}

/* the writer's next step: called with interrupts off, from EE_READY_vect (which has masked its level-triggered source)
 * or lg_hal_persist; it runs preemptible, so the slot timer never waits for it, and a call while it runs only returns
 * (the running one re-arms EE_READY at its end) */
static volatile uint8_t ee_in;
static void ee_work(void)
{
    if (ee_in)
        return;
    ee_in = 1;
    sei();
    uint8_t pos = ee_pos;
    for (;;) {
        if (pos == 0xff) {
            if (!ee_dirty)
                break; /* idle */
            ee_dirty = 0;
            for (uint8_t i = 0; i < LG_EE_SIZE; i++) /* a change made meanwhile sets ee_dirty again: written next */
                ee_snap[i] = ee_img[i];
            ee_snap[LG_EE_SEQ]++;
            uint16_t crc = ee_crc(ee_snap);
            ee_snap[LG_EE_CRC] = (uint8_t)crc;
            ee_snap[LG_EE_CRC + 1] = (uint8_t)(crc >> 8);
            pos = 0;
        }
        uint8_t base = ee_current == LG_EE_COPY_A ? LG_EE_COPY_B : LG_EE_COPY_A;
        while (pos < LG_EE_SIZE && eeprom_read_byte((const uint8_t *)(uint16_t)(base + pos)) == ee_snap[pos])
            pos++; /* unchanged bytes cost no write (and no wear) */
        if (pos == LG_EE_SIZE) { /* the copy is complete, its CRC last: it is the current one now */
            ee_current = base;
            ee_img[LG_EE_SEQ] = ee_snap[LG_EE_SEQ];
            pos = 0xff;
            continue; /* a change made meanwhile goes into the other copy at once */
        }
        cli(); /* EEPE must follow EEMPE within four cycles */
        EEAR = (uint16_t)(base + pos);
        EEDR = ee_snap[pos];
        EECR = _BV(EEMPE);
        EECR |= _BV(EEPE);
        sei();
        pos++;
        break;
    }
    cli();
    ee_pos = pos;
    ee_in = 0;
    if (pos != 0xff)
        EECR |= _BV(EERIE); /* the next byte when this write is done */
}

ISR(EE_READY_vect)
{
    EECR &= ~_BV(EERIE);
    ee_work();
}

void lg_hal_persist(uint8_t offset, uint16_t value, uint8_t size)
{
    ee_img[offset] = (uint8_t)value;
    if (size > 1)
        ee_img[offset + 1] = (uint8_t)(value >> 8);
    ee_dirty = 1;
    uint8_t sreg = SREG;
    cli();
    if (ee_pos == 0xff)
        ee_work(); /* idle: start now (EE_READY fires only while armed, and simavr raises it only after a write) */
    else
        EECR |= _BV(EERIE);
    SREG = sreg;
}

static uint16_t word_at(const uint8_t *r, uint8_t at) { return (uint16_t)(r[at] | (uint16_t)r[at + 1] << 8); }

static void load_persist(struct lg_persist *p)
{
    eeprom_read_block(ee_img, (const void *)LG_EE_COPY_A, LG_EE_SIZE);
    eeprom_read_block(ee_snap, (const void *)LG_EE_COPY_B, LG_EE_SIZE);
    uint8_t a = ee_valid(ee_img), b = ee_valid(ee_snap);
    ee_current = LG_EE_COPY_A;
    if (b && (!a || (int8_t)(ee_snap[LG_EE_SEQ] - ee_img[LG_EE_SEQ]) > 0)) { /* B is the newer */
        for (uint8_t i = 0; i < LG_EE_SIZE; i++)
            ee_img[i] = ee_snap[i];
        ee_current = LG_EE_COPY_B;
    }
    /* the flash identity record (board.h), once per change: the unit is what it was last flashed to be */
    memcpy_P(ee_snap, (const void *)LG_PROVISION_FLASH, LG_EE_SIZE);
    if (ee_valid(ee_snap) && (!(a || b) || word_at(ee_img, LG_EE_STAMP) != word_at(ee_snap, LG_EE_CRC))) {
        uint8_t seq = ee_img[LG_EE_SEQ]; /* the new record follows the current one */
        for (uint8_t i = 0; i < LG_EE_SIZE; i++)
            ee_img[i] = ee_snap[i];
        ee_img[LG_EE_STAMP] = ee_snap[LG_EE_CRC];
        ee_img[LG_EE_STAMP + 1] = ee_snap[LG_EE_CRC + 1];
        ee_img[LG_EE_SEQ] = seq;
        ee_dirty = 1; /* written (into the other copy) once interrupts run */
        a = 1;
    }
    const uint8_t *r = ee_img;
    if (!(a || b) || r[LG_EE_ADDRESS] >= LEGNET_BROADCAST || word_at(r, LG_EE_NETWORK_ID) > LEGNET_NETWORK_ID_MAX) {
        p->address = LG_UNPROVISIONED; /* blank, torn beyond use or nonsense: listen, never transmit */
        p->network_id = 0;
        p->calibrated = 0;
        p->factory_offset = 0;
        for (uint8_t i = 0; i < LEGNET_N_CAL_REGISTERS; i++)
            p->cal[i] = 0;
        return;
    }
    p->address = r[LG_EE_ADDRESS];
    p->network_id = word_at(r, LG_EE_NETWORK_ID);
    p->calibrated = r[LG_EE_CALIBRATED] == 1;
    p->factory_offset = word_at(r, LG_EE_FACTORY_OFFSET);
    for (uint8_t i = 0; i < LEGNET_N_CAL_REGISTERS; i++)
        p->cal[i] = word_at(r, (uint8_t)(LG_EE_CAL + 2 * i));
}

int main(void)
{
    struct lg_persist p;
    count_reset();
    load_persist(&p);
    p.resets = (uint16_t)((uint16_t)brownout_resets << 8 | watchdog_resets);
    lg_init(&slave, &p);

    /* USART0: 8N1 at LEGNET_BAUD; U2X0 before UBRR0L (simavr fixes the byte timing when UBRR0L is written) */
    UCSR0A = 0;
    UBRR0H = (uint8_t)(LG_UBRR >> 8);
    UBRR0L = (uint8_t)LG_UBRR;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);

    /* ADC0 against AVcc, 125 kHz ADC clock (F_CPU / 128): 104 us per conversion, done long before the sync frame ends */
    ADMUX = _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    DIDR0 = _BV(ADC0D);

    /* the transmitter's key (the radio's TX enable), down: OC0B of Timer0's one-shot (board.h), idle at 0 (TOP) */
    LG_KEY_PORT &= ~_BV(LG_KEY_BIT);
    OCR0A = 0;
    OCR0B = (uint8_t)LG_SHOT_OCR;
    TCCR0A = _BV(COM0B1) | _BV(COM0B0) | _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(WGM02) | _BV(CS01) | _BV(CS00);
    LG_KEY_DDR |= _BV(LG_KEY_BIT);

    /* Timer1: normal mode, no prescaler */
    TCCR1A = 0;
    TCCR1B = _BV(CS10);
    TIMSK1 = _BV(TOIE1);

    /* the watchdog: 15 ms without Timer1's overflow interrupt (every 4.1 ms) having run, seen from this loop, resets
     * the unit (a hang with interrupts off, or an interrupt that never returns; a stuck key with it) */
    wdt_enable(WDTO_15MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    if (ee_dirty) { /* a flash identity record taken at boot: into the EEPROM now */
        cli();
        ee_work();
        sei();
    }
    uint16_t seen = timer_high;
    for (;;) {
        sleep_enable();
        sleep_cpu();
        sleep_disable();
        if (timer_high != seen) {
            seen = timer_high;
            wdt_reset();
        }
    }
}
