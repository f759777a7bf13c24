/* legnet_avr_master: the C master firmware on an emulated ATmega1284P (libsimavr), in lock-step with its peer
 * (docs/hil.md "The C master").
 *
 * Loads the master ELF into one emulated ATmega1284P at 16 MHz. Emulated time starts at 0 and moves only when the peer
 * says so ('A'), so a run is deterministic and as fast as the host allows. USART0 is the radio: what the firmware
 * writes is serialised here on the USART's own bit clock (a start bit on the clock's next edge after the write, or
 * right after the previous stop bit; the clock restarts when UBRR0L is written, as the ATmega1284P datasheet says and
 * the firmware uses for an exact sync start) and leaves as a frame stamped with its first bit; frames from the peer
 * (the slaves' replies) are put on the receiver at their own times, RXC raised at the stop bit's vote (the same USART
 * model as legnet_avr_board.c, whose notes on simavr 1.6 apply). USART1 is the host line (SPEC 12): bytes the
 * firmware sends are passed to the peer as they are; bytes from the peer are put on the receiver one per 10 bit times
 * at the host baud. The transmitter key (PD4) is checked against every radio frame.
 *
 * Little-endian binary records on stdin / stdout:
 *   in   'F' t_start:i64 len:u8 data   a frame on the master's radio receiver, first bit at t_start (ns)
 *        'H' len:u8 data               bytes for the master's host line, from the present emulated time on
 *        'A' t:i64                     run up to time t, then answer 'D'
 *        'X'                           reset the MCU now (its external reset pin; what is on its lines is lost)
 *        'Q'                           stop
 *   out  'R' t0:i64                    ready (t0 = 0)
 *        'F' t_start:i64 len:u8 data   a radio frame the master sent (its first bit at t_start)
 *        'H' len:u8 data               bytes the master sent on its host line
 *        'D' t:i64                     the master has run up to t (its output up to t came before)
 *        'T' len:u16 json              statistics, at the end
 */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#include "harness_io.h"

#define F_CPU_HZ 16000000ULL
#define BAUD 50000ULL
#define CYCLES_PER_BIT (F_CPU_HZ / BAUD)
#define CYCLES_PER_CHAR (10 * CYCLES_PER_BIT)
#define PRESCALER_CYCLES (CYCLES_PER_BIT / 16)
#define RXC_AFTER_DETECT (153 * PRESCALER_CYCLES)
#define UART_PUMP_CYCLES 16
#define HOST_BAUD 500000ULL
#define HOST_CYCLES_PER_CHAR (10 * F_CPU_HZ / HOST_BAUD)
#define KEY_PIN 4
#define MAX_FRAME 32
#define RXQ 256
#define HQ 4096

static avr_t *avr;
static avr_uart_t *uart0, *uart1;
static uint64_t prescaler_base, ubrr_writes;
/* radio out */
static uint8_t tx[MAX_FRAME];
static int tx_len;
static uint64_t tx_start, line_free, tx_written, frames_out;
/* the MCU's two receivers: characters put on each UART's input at their own emulated cycles (inject) */
struct timed_char {
    uint64_t at;
    uint8_t byte;
};
struct rx_line {
    avr_irq_t *irq; /* the UART's input */
    struct timed_char *q; /* a ring of size characters, head - tail of them waiting */
    unsigned size, head, tail;
};
static struct timed_char radio_chars[RXQ], host_chars[HQ];
static struct rx_line radio_in = {NULL, radio_chars, RXQ, 0, 0}, host_in = {NULL, host_chars, HQ, 0, 0};
/* radio in */
static uint64_t frames_in, late_inputs, bad_input, resets;
/* host line */
static uint8_t host_out[HQ];
static unsigned host_out_n;
static uint64_t host_bytes_out, host_bytes_in;
static uint64_t host_line_free;
/* the key */
static int key_up;
static uint64_t key_rise, unkeyed_frames, key_lead_min = UINT64_MAX, key_lead_max, key_short_frames;
static uint64_t kq_start[8], kq_end[8];
static unsigned kq_n;

static int64_t cycles_to_ns(uint64_t c) { return (int64_t)(c * 1000ULL / (F_CPU_HZ / 1000000ULL)); }
static uint64_t ns_to_cycles(int64_t t) { return t <= 0 ? 0 : (uint64_t)t * (F_CPU_HZ / 1000000ULL) / 1000ULL; }

static uint64_t next_tick(uint64_t c, uint64_t period)
{
    uint64_t base = prescaler_base;
    return c < base ? base + period : base + ((c - base) / period + 1) * period;
}

static void flush_tx(void)
{
    if (!tx_len)
        return;
    uint8_t rec[10 + MAX_FRAME];
    int64_t t = cycles_to_ns(tx_start);
    rec[0] = 'F';
    memcpy(rec + 1, &t, 8);
    rec[9] = (uint8_t)tx_len;
    memcpy(rec + 10, tx, (size_t)tx_len);
    write_all(rec, 10 + (size_t)tx_len);
    frames_out++;
    tx_len = 0;
}

static void flush_host(void)
{
    unsigned p = 0;
    while (p < host_out_n) {
        unsigned n = host_out_n - p > 255 ? 255 : host_out_n - p;
        uint8_t hdr[2] = {'H', (uint8_t)n};
        write_all(hdr, 2);
        write_all(host_out + p, n);
        p += n;
    }
    host_out_n = 0;
}

static void radio_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    uint64_t now = avr->cycle;
    uint64_t start = line_free > now ? line_free : next_tick(now, CYCLES_PER_BIT);
    if (tx_len && (start != line_free || tx_len == MAX_FRAME))
        flush_tx();
    if (!tx_len) {
        tx_start = start;
        if (kq_n == 8) {
            unkeyed_frames++;
            memmove(kq_start, kq_start + 1, 7 * sizeof kq_start[0]);
            memmove(kq_end, kq_end + 1, 7 * sizeof kq_end[0]);
            kq_n--;
        }
        kq_start[kq_n++] = start;
    }
    tx[tx_len++] = (uint8_t)value;
    line_free = start + CYCLES_PER_CHAR;
    kq_end[kq_n - 1] = line_free;
    tx_written = now;
}

static void host_tx(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    if (host_out_n == HQ)
        flush_host();
    host_out[host_out_n++] = (uint8_t)value;
    host_bytes_out++;
}

static void key_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    uint64_t now = avr->cycle;
    if (value && !key_up)
        key_rise = now;
    if (!value && key_up) {
        unsigned keep = 0;
        for (unsigned i = 0; i < kq_n; i++) {
            if (kq_start[i] >= now) {
                kq_start[keep] = kq_start[i], kq_end[keep] = kq_end[i], keep++;
                continue;
            }
            if (kq_start[i] < key_rise) {
                unkeyed_frames++;
                continue;
            }
            uint64_t lead = kq_start[i] - key_rise;
            if (lead < key_lead_min)
                key_lead_min = lead;
            if (lead > key_lead_max)
                key_lead_max = lead;
            if (now < kq_end[i])
                key_short_frames++;
        }
        kq_n = keep;
    }
    key_up = value != 0;
}

static void ubrr0l_written(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr, (void)v, (void)param;
    prescaler_base = a->cycle;
    ubrr_writes++;
}

/* a cycle timer: the characters of the line (param) due by now onto its UART; again at the next one's cycle */
static avr_cycle_count_t inject(avr_t *a, avr_cycle_count_t when, void *param)
{
    struct rx_line *l = param;
    (void)a;
    while (l->tail != l->head && l->q[l->tail % l->size].at <= when) {
        avr_raise_irq(l->irq, l->q[l->tail % l->size].byte);
        l->tail++;
    }
    return l->tail != l->head ? l->q[l->tail % l->size].at : 0;
}

static int rx_line_push(struct rx_line *l, uint64_t at, uint8_t byte) /* 0: the ring is full */
{
    if (l->head - l->tail >= l->size)
        return 0;
    l->q[l->head % l->size].at = at;
    l->q[l->head % l->size].byte = byte;
    l->head++;
    return 1;
}

static void rx_line_arm(struct rx_line *l, int was_empty, uint64_t now) /* after pushing: a timer if none runs */
{
    if (was_empty && l->tail != l->head) {
        uint64_t next = l->q[l->tail % l->size].at;
        avr_cycle_timer_register(avr, next > now ? next - now : 1, inject, l);
    }
}

static void radio_receive(int64_t t_start, const uint8_t *data, int len)
{
    uint64_t first = ns_to_cycles(t_start), now = avr->cycle;
    int was_empty = radio_in.tail == radio_in.head;
    for (int i = 0; i < len; i++) {
        uint64_t edge = first + (uint64_t)i * CYCLES_PER_CHAR;
        uint64_t at = next_tick(edge, PRESCALER_CYCLES) + RXC_AFTER_DETECT - UART_PUMP_CYCLES;
        if (at <= now) {
            late_inputs++; /* the peer sent it after the master ran past its time: a lock-step peer never does */
            at = now + 1;
        }
        if (!rx_line_push(&radio_in, at, data[i]))
            break;
    }
    rx_line_arm(&radio_in, was_empty, now);
}

static void host_receive(const uint8_t *data, int len)
{
    uint64_t now = avr->cycle;
    int was_empty = host_in.tail == host_in.head;
    uint64_t t = host_line_free > now ? host_line_free : now + HOST_CYCLES_PER_CHAR;
    for (int i = 0; i < len; i++, t += HOST_CYCLES_PER_CHAR) {
        if (!rx_line_push(&host_in, t, data[i]))
            break;
        host_bytes_in++;
    }
    host_line_free = t;
    rx_line_arm(&host_in, was_empty, now); /* its first character is after now: t starts a character time on */
}

static int run_until(uint64_t target)
{
    if (avr->cycle < target)
        avr_cycle_timer_register(avr, target - avr->cycle, stop_here, NULL);
    while (avr->cycle < target) {
        int state = avr_run(avr);
        /* the radio: the harness times the characters itself, simavr's byte pump only hands each one over (see the
         * board); the host line keeps simavr's own pacing (one byte per 11 bit times: 22 us at 500 kbaud, silicon 20) */
        if (uart0->cycles_per_byte != UART_PUMP_CYCLES)
            uart0->cycles_per_byte = UART_PUMP_CYCLES;
        if (state == cpu_Done || state == cpu_Crashed)
            return state;
        if (tx_len && avr->cycle >= tx_written + CYCLES_PER_BIT)
            flush_tx();
    }
    return avr->state;
}

static void print_stats(void)
{
    char js[1024];
    int n = snprintf(js, sizeof js,
                     "{\"frames_in\":%" PRIu64 ",\"frames_out\":%" PRIu64 ",\"late_inputs\":%" PRIu64 ",\"bad_input\":%" PRIu64
                     ",\"host_bytes_out\":%" PRIu64 ",\"host_bytes_in\":%" PRIu64 ",\"cycles\":%" PRIu64
                     ",\"key_lead_us_min\":%.2f,\"key_lead_us_max\":%.2f,\"unkeyed_frames\":%" PRIu64
                     ",\"key_short_frames\":%" PRIu64 ",\"ubrr_writes\":%" PRIu64 ",\"resets\":%" PRIu64 "}",
                     frames_in, frames_out, late_inputs, bad_input, host_bytes_out, host_bytes_in, (uint64_t)avr->cycle,
                     key_lead_min == UINT64_MAX ? 0.0 : key_lead_min * 1e6 / F_CPU_HZ, key_lead_max * 1e6 / F_CPU_HZ,
                     unkeyed_frames, key_short_frames, ubrr_writes, resets);
    uint8_t hdr[3] = {'T', (uint8_t)(n & 0xff), (uint8_t)(n >> 8)};
    write_all(hdr, 3);
    write_all(js, (size_t)n);
}

static void quiet_logger(avr_t *a, const int level, const char *format, va_list ap)
{
    (void)a;
    if (level <= LOG_ERROR) {
        fputs("legnet-avr-master: simavr: ", stderr);
        vfprintf(stderr, format, ap);
    }
}

static int read_exact(uint8_t *buf, size_t n)
{
    while (n) {
        ssize_t k = read(0, buf, n);
        if (k == 0)
            return -1;
        if (k < 0) {
            if (errno == EINTR)
                continue;
            return -1;
        }
        buf += k;
        n -= (size_t)k;
    }
    return 0;
}

static avr_uart_t *find_uart(char name)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (io->kind && !strcmp(io->kind, "uart") && io->irq_ioctl_get == (uint32_t)AVR_IOCTL_UART_GETIRQ(name))
            return (avr_uart_t *)io;
    return NULL;
}

int main(int argc, char **argv)
{
    if (argc != 2 || argv[1][0] == '-') {
        fprintf(stderr, "usage: legnet-avr-master MASTER.elf   (lock-step records on stdin/stdout: docs/hil.md)\n");
        return 2;
    }
    if (access(argv[1], R_OK) != 0) {
        fprintf(stderr, "legnet-avr-master: %s: %s\n", argv[1], strerror(errno));
        return 2;
    }
    avr_global_logger_set(quiet_logger);
    static elf_firmware_t fw;
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "legnet-avr-master: %s: not an AVR ELF\n", argv[1]);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega1284p");
    if (!avr) {
        fprintf(stderr, "legnet-avr-master: simavr has no atmega1284p\n");
        return 2;
    }
    avr_init(avr);
    avr->frequency = (uint32_t)F_CPU_HZ;
    avr_load_firmware(avr, &fw);
    avr->frequency = (uint32_t)F_CPU_HZ;
    avr->avcc = avr->aref = avr->vcc = 5000;
    avr->log = 0;
    avr->sleep = no_sleep; /* simavr would pace a sleeping core on the wall clock: time here is the peer's */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('1'), &flags);
    uart0 = find_uart('0');
    uart1 = find_uart('1');
    if (!uart0 || !uart1) {
        fprintf(stderr, "legnet-avr-master: the emulated MCU lacks USART0 or USART1\n");
        return 2;
    }
    radio_in.irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    host_in.irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), radio_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUTPUT), host_tx, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), KEY_PIN), key_pin, NULL);
    avr_register_io_write(avr, 0xC4 /* UBRR0L */, ubrr0l_written, NULL);

    int64_t t0 = 0;
    uint8_t ready[9] = {'R'};
    memcpy(ready + 1, &t0, 8);
    write_all(ready, sizeof ready);
    int rc = 0;
    for (;;) {
        uint8_t type;
        if (read_exact(&type, 1) < 0 || type == 'Q')
            break;
        if (type == 'A') {
            int64_t t;
            if (read_exact((uint8_t *)&t, 8) < 0)
                break;
            int state = run_until(ns_to_cycles(t));
            if (state == cpu_Done || state == cpu_Crashed) {
                fprintf(stderr, "legnet-avr-master: firmware stopped (%s) at cycle %" PRIu64 "\n",
                        state == cpu_Done ? "sleep with interrupts off" : "crashed", (uint64_t)avr->cycle);
                rc = 3;
                break;
            }
            flush_host();
            uint8_t done[9] = {'D'};
            memcpy(done + 1, &t, 8);
            write_all(done, sizeof done);
        } else if (type == 'F') {
            uint8_t hdr[9], data[255];
            if (read_exact(hdr, 9) < 0 || read_exact(data, hdr[8]) < 0)
                break;
            int64_t t;
            memcpy(&t, hdr, 8);
            if (hdr[8] >= 1 && hdr[8] <= MAX_FRAME) {
                frames_in++;
                radio_receive(t, data, hdr[8]);
            } else
                bad_input++;
        } else if (type == 'X') {
            flush_tx();
            avr_reset(avr); /* simavr drops its cycle timers too: the queued input goes with them */
            avr->data[0x54] = 0x02; /* MCUSR: EXTRF (simavr 1.6 leaves the flags clear) */
            radio_in.tail = radio_in.head;
            host_in.tail = host_in.head;
            host_line_free = 0;
            prescaler_base = avr->cycle;
            resets++;
        } else if (type == 'H') {
            uint8_t n, data[255];
            if (read_exact(&n, 1) < 0 || read_exact(data, n) < 0)
                break;
            host_receive(data, n);
        } else
            bad_input++;
    }
    flush_tx();
    flush_host();
    print_stats();
    return rc;
}
