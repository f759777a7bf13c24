/* legnet_avr_board: an emulated LegNet bench board on libsimavr (docs/hil.md "Emulated AVR boards").
 *
 * Loads the slave firmware ELF into N emulated ATmega328Ps (16 MHz) and steps them in lock-step on one emulated time
 * line, mapped onto CLOCK_MONOTONIC: emulated cycle c is monotonic time t0 + c / F_CPU. The emulation runs `lag`
 * behind the wall clock, so a master frame that arrives here up to `lag` after its first bit is still put on every
 * board's UART at exactly its own time. Each board's UART output is stamped with the emulated time of its first bit,
 * so what leaves this process carries the firmware's slot timing, not the host's scheduling (SPEC 11.2).
 *
 * Corrections of simavr 1.6 made here, so the board behaves as silicon (the ATmega328P datasheet; docs/hil.md): simavr
 * raises receive-complete one 11-bit "byte time" after a character is injected and queues a character behind an unread
 * one, so the harness forces that pump period to 1 us and injects each character 1 us before a real USART would raise
 * RXC (at its stop-bit vote, timed from the baud prescaler's phase: see PRESCALER_CYCLES); simavr hands output bytes
 * over at the UDR0 write, so the harness serialises them itself, each start bit on the transmitter's bit clock
 * (characters written within a bit time of each other form one frame, so a frame leaves as soon as it is known, not
 * when its last stop bit has been emulated: firmware fills UDR0's buffer at once, as this firmware does); the ADC
 * samples ADC0 1.5 ADC clocks after the conversion starts (12 us at F_CPU / 128), simavr at the start; the sleep
 * callback never usleeps (the harness paces the emulation); the UART's poll-sleep and stdio flags are cleared; AVcc
 * is 5 V; the transmitter key, OC0B of Timer0's one-shot, is modelled here (simavr 1.6 does not: shot_armed). The key
 * is checked against every frame when it drops: raised before the first start bit
 * (key_lead_us_*), dropped after the last stop bit (key_short_frames, key_tail_us_min), held how long (key_hold_us_max).
 *
 * Its peer (legnet/boards/avr.py) speaks little-endian binary records on stdin / stdout:
 *   in   'F' t_start:i64 len:u8 data      a master frame for every board, first bit at t_start (ns, CLOCK_MONOTONIC)
 *        'G' board:u8 t_start:i64 len:u8 data   a frame for one board's receiver only (a radio medium's delivery)
 *        'S' board:u8 t:i64 uv:i32        the voltage on a board's ADC0 from time t on (linearly interpolated)
 *        'A' t:i64                        --lockstep only: run every board up to time t, then answer 'D'
 *        'P' / 'E' board:u8 addr:u16 len:u8   read a board's RAM / EEPROM: answered 'p' / 'e' len:u8 bytes
 *        'K'                              the statistics now, as a 'T' record
 *        'Q'                              stop
 *   out  'R' n:u8 t0:i64                  ready: every board loaded and running
 *        'F' board:u8 t_start:i64 len:u8 data   a frame a board sent
 *        'D' t:i64                        --lockstep: every board has run up to t (its frames came before)
 *        'T' len:u16 json                 statistics, at the end (and on 'K')
 * With --lockstep the wall clock plays no part: time is what the peer says (t0 = 0), the emulation advances only on
 * 'A', so a run is deterministic and as fast as the host allows (the conformance suite's avr:// target).
 * With --selftest it runs one board as fast as it can until the firmware stops (sleep with interrupts off) and copies
 * its UART output to stdout: the firmware's unit tests run on the emulator this way.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_adc.h>
#include <simavr/avr_eeprom.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#include "harness_io.h"

#define MAX_BOARDS 15
/* the transmitter key: PD5 as OC0B of Timer0's one-shot (board.h), which simavr 1.6 does not model: see shot_armed */
#define T0_PRESCALE 64
#define IO_GTCCR 0x43
#define IO_TCCR0A 0x44
#define IO_TCCR0B 0x45
#define IO_TCNT0 0x46
#define IO_OCR0A 0x47
#define IO_OCR0B 0x48
#define RXQ 512
#define STRAIN_POINTS 256
#define MAX_FRAME 32
#define F_CPU_HZ 16000000ULL
#define BAUD 50000ULL
#define CYCLES_PER_BIT (F_CPU_HZ / BAUD)
#define CYCLES_PER_CHAR (10 * CYCLES_PER_BIT)
/* The USART as the ATmega328P datasheet describes it (USART0 chapter), not as simavr 1.6 does it. The baud-rate
 * prescaler is a down-counter reloaded with UBRR0 (so it ticks every UBRR0 + 1 = 20 cycles) that restarts when UBRR0L is
 * written; the receiver samples the line on its ticks (16 per bit), the transmitter shifts on every 16th. Modelled
 * here: the prescaler and the transmitter's bit clock both count from the last UBRR0L write (the datasheet: a UBRR0L
 * write "will trigger an immediate update of the baud rate prescaler"); a start bit goes out on the bit clock's next
 * edge after UDR0 is loaded (so up to one bit after the write), or right after the previous stop bit; the receiver
 * takes a start bit at its first sample tick with the line low and votes the stop bit at its samples 8-10, raising RXC
 * at the 10th: 153 sample ticks after the one that saw the start bit. */
#define PRESCALER_CYCLES (CYCLES_PER_BIT / 16)
#define ADC_SAMPLE_DELAY_CYCLES (3 * 128 / 2) /* 1.5 ADC clocks at the firmware's F_CPU / 128 */
#define RXC_AFTER_DETECT (153 * PRESCALER_CYCLES)
#define UART_PUMP_CYCLES 16 /* simavr's receive pump period, forced: RXC rises 1 us after a character is injected */

struct rx_char { uint64_t at; uint8_t byte; };
struct strain_point { int64_t t_ns; int32_t uv; };

struct board {
    int index;
    avr_t *avr;
    avr_uart_t *uart;
    avr_irq_t *uart_in, *adc_in;
    struct rx_char rxq[RXQ];
    unsigned rx_head, rx_tail;
    /* the frame being sent: bytes back to back on the line */
    uint8_t tx[MAX_FRAME];
    int tx_len;
    uint64_t tx_start, line_free; /* cycles: first bit of the frame; when the line is free again */
    uint64_t tx_written;          /* cycle of the last UDR0 write */
    struct strain_point strain[STRAIN_POINTS];
    unsigned n_strain;
    /* interrupt timing: entry cycle per nesting level, worst duration per vector */
    uint8_t isr_vec[16];
    uint64_t isr_entry[16];
    unsigned isr_depth;
    uint64_t isr_max[32];
    uint64_t isr_count[32];
    uint64_t frames_out, adc_conversions;
    /* the receiver's last off interval [deaf_start, deaf_end) in cycles (deaf_end = UINT64_MAX while still off) */
    int rx_on;
    uint64_t deaf_start, deaf_end;
    uint64_t deaf_drops, ran_ahead_cycles;
    uint64_t steps; /* avr_run calls: instructions, and sleeps cut short */
    /* the transmitter key (PD5, the one-shot modelled below, board.h): when it last rose, and the lead of every frame's first bit over it */
    uint64_t key_rise;
    int key_up;
    uint64_t key_lead_min, key_lead_max, unkeyed_frames, key_lead_min_at;
    /* frames on the line not yet checked against the key (checked when it drops): first bit, end of the last stop bit */
    struct { uint64_t start, end; } kq[8];
    unsigned kq_n;
    int64_t key_tail_min;        /* key-down minus the frame's end: negative = dropped before the stop bit ended */
    uint64_t key_short_frames;   /* frames whose stop bit the key cut */
    uint64_t key_hold_max;       /* longest key-up */
    uint64_t prescaler_base;     /* the cycle of the last UBRR0L write: the prescaler and bit clock count from it */
    uint64_t t0_prescaler_base;  /* the cycle of the last GTCCR.PSRSYNC write: Timer0's clk/64 ticks count from it */
    uint64_t shots;              /* one-shots armed (TCNT0 writes in the one-shot mode) */
    uint64_t ubrr_writes;
};

static struct board boards[MAX_BOARDS];
static int n_boards = 6;
static int64_t t0_ns;
static uint64_t late_inputs, frames_in, bad_input;
#define RUN_AHEAD_NS 10000000LL /* a deaf board runs at most this far ahead of the wall clock */
/* how long after its first bit a master frame reached the harness: counts per bucket (upper bounds in us) */
static const int64_t delay_bucket_us[] = {250, 500, 1000, 2000, 3000, 5000, 10000, 20000, INT64_MAX};
#define N_DELAY_BUCKETS (sizeof delay_bucket_us / sizeof delay_bucket_us[0])
static uint64_t delay_hist[N_DELAY_BUCKETS];
static int64_t delay_max_ns;
static volatile sig_atomic_t stopping;
static int raw_output; /* --selftest: UART bytes as they are, not records */
static int lockstep;   /* --lockstep: time is the peer's */

/* ---- --vcd FILE: TXD, RXD, the key and the ADC trigger of every board, as a value change dump ----
 * Times are emulated cycles since the start (timescale 100 ps: 625 per cycle at 16 MHz). Signals are known ahead of
 * their times (a frame's bits when it is written or received), so changes are buffered and written in time order up
 * to the time every board has reached. */
enum { SIG_TXD = 0, SIG_RXD = 1, SIG_KEY = 2, SIG_ADC = 3, N_SIGS = 4 };
static const char *const sig_name[N_SIGS] = {"txd", "rxd", "key", "adc_trigger"};
struct vcd_change { uint64_t at, order; uint8_t board, sig, value; };
static FILE *vcd;
static struct vcd_change *vcd_buf;
static size_t vcd_n, vcd_cap;
static uint64_t vcd_order;
static uint8_t vcd_last[MAX_BOARDS][N_SIGS];
static uint64_t vcd_time_written = UINT64_MAX;

static void vcd_change(int board, int sig, uint64_t at, int value)
{
    if (!vcd)
        return;
    if (vcd_n == vcd_cap) {
        vcd_cap = vcd_cap ? 2 * vcd_cap : 4096;
        vcd_buf = realloc(vcd_buf, vcd_cap * sizeof *vcd_buf);
        if (!vcd_buf) {
            fprintf(stderr, "legnet-avr-board: --vcd: out of memory\n");
            exit(3);
        }
    }
    vcd_buf[vcd_n++] = (struct vcd_change){at, vcd_order++, (uint8_t)board, (uint8_t)sig, (uint8_t)value};
}

static void vcd_char(int board, int sig, uint64_t start, uint8_t byte) /* 8N1, least significant bit first */
{
    vcd_change(board, sig, start, 0);
    for (int i = 0; i < 8; i++)
        vcd_change(board, sig, start + (uint64_t)(1 + i) * CYCLES_PER_BIT, (byte >> i) & 1);
    vcd_change(board, sig, start + 9 * CYCLES_PER_BIT, 1);
}

static int vcd_cmp(const void *a, const void *b)
{
    const struct vcd_change *x = a, *y = b;
    if (x->at != y->at)
        return x->at < y->at ? -1 : 1;
    return x->order < y->order ? -1 : x->order > y->order;
}

static void vcd_header(int n)
{
    fprintf(vcd, "$comment legnet-avr-board: emulated ATmega328P slave boards, cycles at 16 MHz $end\n"
                 "$timescale 100 ps $end\n");
    for (int i = 0; i < n; i++) {
        fprintf(vcd, "$scope module board%d $end\n", i);
        for (int k = 0; k < N_SIGS; k++)
            fprintf(vcd, "$var wire 1 %c%c %s $end\n", 'A' + k, 'a' + i, sig_name[k]);
        fprintf(vcd, "$upscope $end\n");
    }
    fprintf(vcd, "$enddefinitions $end\n#0\n$dumpvars\n");
    for (int i = 0; i < n; i++)
        for (int k = 0; k < N_SIGS; k++) {
            vcd_last[i][k] = k == SIG_TXD || k == SIG_RXD; /* the lines idle at mark, key and trigger low */
            fprintf(vcd, "%d%c%c\n", vcd_last[i][k], 'A' + k, 'a' + i);
        }
    fprintf(vcd, "$end\n");
    vcd_time_written = 0;
}

static void vcd_flush(uint64_t upto) /* everything at or before `upto` is final */
{
    if (!vcd || !vcd_n)
        return;
    qsort(vcd_buf, vcd_n, sizeof *vcd_buf, vcd_cmp);
    size_t k = 0;
    for (; k < vcd_n && vcd_buf[k].at <= upto; k++) {
        struct vcd_change *c = &vcd_buf[k];
        if (vcd_last[c->board][c->sig] == c->value)
            continue;
        vcd_last[c->board][c->sig] = c->value;
        if (c->at != vcd_time_written) {
            fprintf(vcd, "#%" PRIu64 "\n", c->at * 625);
            vcd_time_written = c->at;
        }
        fprintf(vcd, "%d%c%c\n", c->value, 'A' + c->sig, 'a' + c->board);
    }
    memmove(vcd_buf, vcd_buf + k, (vcd_n - k) * sizeof *vcd_buf);
    vcd_n -= k;
}

/* --crystal-ppm: every board's crystal runs that much fast, so an emulated cycle lasts 62.5 ns / (1 + ppm); exact
 * (and the same as integer arithmetic) at 0 */
static double ns_per_cycle = 1e9 / F_CPU_HZ;
static int64_t cycles_to_ns(uint64_t c) { return t0_ns + (int64_t)floor((double)c * ns_per_cycle); }
static uint64_t ns_to_cycles(int64_t t)
{
    int64_t d = t - t0_ns;
    return d <= 0 ? 0 : (uint64_t)floor((double)d / ns_per_cycle);
}

/* ---- UART in: characters put on the line at their own times ---- */
static avr_cycle_count_t inject(avr_t *avr, avr_cycle_count_t when, void *param)
{
    struct board *b = param;
    (void)avr;
    while (b->rx_tail != b->rx_head && b->rxq[b->rx_tail % RXQ].at <= when) {
        avr_raise_irq(b->uart_in, b->rxq[b->rx_tail % RXQ].byte);
        b->rx_tail++;
    }
    return b->rx_tail != b->rx_head ? b->rxq[b->rx_tail % RXQ].at : 0;
}

static int deaf_at(const struct board *b, uint64_t at) { return at >= b->deaf_start && at < b->deaf_end; }

/* a prescaler's first tick after cycle c, counting from `base` */
static uint64_t next_tick_from(uint64_t base, uint64_t c, uint64_t period)
{
    return c < base ? base + period : base + ((c - base) / period + 1) * period;
}

/* the USART prescaler's first tick after cycle c (it counts from the last UBRR0L write) */
static uint64_t next_tick(const struct board *b, uint64_t c, uint64_t period)
{
    return next_tick_from(b->prescaler_base, c, period);
}

static void board_receive(struct board *b, int64_t t_start, const uint8_t *data, int len)
{
    uint64_t first = ns_to_cycles(t_start);
    uint64_t now = b->avr->cycle;
    uint64_t shift = 0;
    for (int i = 0; i < len; i++) {
        /* the master's characters follow each other at its baud rate, in true time, not in this board's cycles
         * (the same at --crystal-ppm 0) */
        uint64_t edge = i ? ns_to_cycles(t_start + (int64_t)i * (int64_t)(CYCLES_PER_CHAR * 1000000000ULL / F_CPU_HZ)) : first;
        vcd_char(b->index, SIG_RXD, edge + shift, data[i]);
        /* RXC rises at the stop bit's vote; simavr raises it UART_PUMP_CYCLES after the injection */
        uint64_t at = next_tick(b, edge, PRESCALER_CYCLES) + RXC_AFTER_DETECT - UART_PUMP_CYCLES + shift;
        if (at <= now) {
            if (deaf_at(b, at)) { /* this board ran ahead with its receiver off: it would not have heard it */
                b->deaf_drops++;
                continue;
            }
            /* arrived too late for its own time: the rest of the frame keeps its shape, shifted */
            if (!shift && b->index == 0)
                late_inputs++;
            shift += now + 1 - at;
            at = now + 1;
        }
        if (b->rx_head - b->rx_tail >= RXQ)
            break;
        b->rxq[b->rx_head % RXQ] = (struct rx_char){at, data[i]};
        b->rx_head++;
    }
    if (b->rx_tail == b->rx_head)
        return;
    uint64_t next = b->rxq[b->rx_tail % RXQ].at;
    avr_cycle_timer_register(b->avr, next > now ? next - now : 1, inject, b);
}

/* ---- UART out ---- */
static void flush_tx(struct board *b)
{
    if (!b->tx_len)
        return;
    if (raw_output) {
        write_all(b->tx, (size_t)b->tx_len);
        b->tx_len = 0;
        return;
    }
    uint8_t rec[1 + 1 + 8 + 1 + MAX_FRAME];
    int64_t t = cycles_to_ns(b->tx_start);
    rec[0] = 'F';
    rec[1] = (uint8_t)b->index;
    memcpy(rec + 2, &t, 8);
    rec[10] = (uint8_t)b->tx_len;
    memcpy(rec + 11, b->tx, (size_t)b->tx_len);
    write_all(rec, 11 + (size_t)b->tx_len);
    b->frames_out++;
    b->tx_len = 0;
}

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    struct board *b = param;
    (void)irq;
    uint64_t now = b->avr->cycle;
    /* the shift register sends one character at a time: the next starts right after the previous stop bit, else on
     * the bit clock's next edge (silicon; simavr starts it at the write) */
    uint64_t start = b->line_free > now ? b->line_free : next_tick(b, now, CYCLES_PER_BIT);
    if (b->tx_len && (start != b->line_free || b->tx_len == MAX_FRAME))
        flush_tx(b);
    int new_frame = !b->tx_len;
    if (new_frame)
        b->tx_start = start;
    b->tx[b->tx_len++] = (uint8_t)value;
    b->line_free = start + CYCLES_PER_CHAR;
    b->tx_written = now;
    vcd_char(b->index, SIG_TXD, start, (uint8_t)value);
    if (raw_output)
        return;
    if (new_frame || !b->kq_n) {
        if (b->kq_n == sizeof b->kq / sizeof b->kq[0]) { /* the key never dropped: the oldest is unkeyed-or-stuck */
            b->unkeyed_frames++;
            memmove(b->kq, b->kq + 1, sizeof b->kq[0] * (b->kq_n - 1));
            b->kq_n--;
        }
        b->kq[b->kq_n].start = start;
        b->kq_n++;
    }
    b->kq[b->kq_n - 1].end = b->line_free;
}

static void check_keyed(struct board *b, uint64_t fall) /* the frames that started before the key dropped at `fall` */
{
    unsigned keep = 0;
    for (unsigned i = 0; i < b->kq_n; i++) {
        uint64_t start = b->kq[i].start, end = b->kq[i].end;
        if (start >= fall) {
            b->kq[keep++] = b->kq[i];
            continue;
        }
        if (!b->key_up || start < b->key_rise) {
            b->unkeyed_frames++; /* on the line with the transmitter off: nobody would hear it */
            continue;
        }
        uint64_t lead = start - b->key_rise;
        if (lead < b->key_lead_min) {
            b->key_lead_min = lead;
            b->key_lead_min_at = start;
        }
        if (lead > b->key_lead_max)
            b->key_lead_max = lead;
        int64_t tail = (int64_t)fall - (int64_t)end;
        if (tail < b->key_tail_min)
            b->key_tail_min = tail;
        if (tail < 0)
            b->key_short_frames++;
    }
    b->kq_n = keep;
}

static void key_change(struct board *b, int value, uint64_t now)
{
    if (value && !b->key_up)
        b->key_rise = now;
    if (!value && b->key_up) {
        check_keyed(b, now);
        if (now - b->key_rise > b->key_hold_max)
            b->key_hold_max = now - b->key_rise;
    }
    b->key_up = value != 0;
    vcd_change(b->index, SIG_KEY, now, value != 0);
}

static avr_cycle_count_t shot_rise(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    key_change(param, 1, when);
    return 0;
}

static avr_cycle_count_t shot_fall(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    key_change(param, 0, when);
    return 0;
}

/* Timer0's one-shot (board.h), as the ATmega328P datasheet describes Timer0 and simavr 1.6 does not: in fast PWM with
 * TOP = OCR0A = 0 (WGM0 = 7) a TCNT0 written above TOP counts on to 0xff and wraps to 0, where it stays; with COM0B = 3
 * OC0B is set at the compare match with OCR0B and cleared at BOTTOM. Ticks every 64 cycles from the last prescaler
 * reset (GTCCR.PSRSYNC): written v, the counter is v + 1 at the first tick after the write, so OC0B rises
 * OCR0B - v ticks and falls 256 - v ticks after the tick before it. Scheduled here when TCNT0 is written; a new write
 * replaces what was pending (the pin, if up, stays up). */
static void shot_armed(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    struct board *b = param;
    (void)addr;
    uint8_t a = avr->data[IO_TCCR0A], c = avr->data[IO_TCCR0B], ocr = avr->data[IO_OCR0B];
    int wgm = (a & 3) | ((c >> 3) & 1) << 2;
    if (wgm != 7 || (a >> 4 & 3) != 3 || (c & 7) != 3 || avr->data[IO_OCR0A] != 0)
        return; /* not the one-shot: the key stays as it is */
    uint64_t now = avr->cycle;
    uint64_t t1 = next_tick_from(b->t0_prescaler_base, now, T0_PRESCALE); /* the first tick: TCNT0 = v + 1 */
    avr_cycle_timer_cancel(avr, shot_rise, b);
    avr_cycle_timer_cancel(avr, shot_fall, b);
    if (v < ocr)
        avr_cycle_timer_register(avr, t1 + (uint64_t)(ocr - v - 1) * T0_PRESCALE - now, shot_rise, b);
    avr_cycle_timer_register(avr, t1 + (uint64_t)(255 - v) * T0_PRESCALE - now, shot_fall, b);
    b->shots++;
}

static void gtccr_written(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)addr;
    if (v & 1) /* PSRSYNC: Timer0's (and Timer1's) prescaler restarts */
        ((struct board *)param)->t0_prescaler_base = avr->cycle;
}

static void ubrrl_written(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    struct board *b = param;
    (void)addr;
    (void)v;
    b->prescaler_base = avr->cycle; /* the prescaler restarts (ATmega328P datasheet, USART0: UBRRnL) */
    b->ubrr_writes++;
}

/* ---- ADC0: sample and hold at the conversion's start ---- */
static int32_t strain_uv_at(struct board *b, int64_t t)
{
    if (!b->n_strain)
        return 0;
    unsigned n = b->n_strain;
    struct strain_point *s = b->strain;
    if (t <= s[0].t_ns)
        return s[0].uv;
    for (unsigned i = 1; i < n; i++) {
        if (t <= s[i].t_ns) {
            int64_t dt = s[i].t_ns - s[i - 1].t_ns;
            if (dt <= 0)
                return s[i].uv;
            return (int32_t)(s[i - 1].uv + (int64_t)(s[i].uv - s[i - 1].uv) * (t - s[i - 1].t_ns) / dt);
        }
    }
    return s[n - 1].uv;
}

static void adc_trigger(struct avr_irq_t *irq, uint32_t value, void *param)
{
    struct board *b = param;
    (void)irq;
    (void)value;
    /* the sample-and-hold closes 1.5 ADC clocks after ADSC (datasheet, ADC: 1.5 of the 13 clocks of a conversion) */
    int32_t uv = strain_uv_at(b, cycles_to_ns(b->avr->cycle + ADC_SAMPLE_DELAY_CYCLES));
    if (uv < 0)
        uv = 0;
    avr_raise_irq(b->adc_in, (uint32_t)((uv + 500) / 1000)); /* simavr takes millivolts */
    b->adc_conversions++;
    vcd_change(b->index, SIG_ADC, b->avr->cycle, 1);
    vcd_change(b->index, SIG_ADC, b->avr->cycle + F_CPU_HZ / 1000000ULL, 0); /* a 1 us mark */
}

static void add_strain(struct board *b, int64_t t, int32_t uv)
{
    /* keep points in time order; drop the oldest when full, and everything older than the one before the present */
    if (b->n_strain && t <= b->strain[b->n_strain - 1].t_ns)
        b->n_strain = 0; /* a new series (the source restarted) */
    if (b->n_strain == STRAIN_POINTS) {
        memmove(b->strain, b->strain + STRAIN_POINTS / 2, sizeof b->strain[0] * (STRAIN_POINTS / 2));
        b->n_strain = STRAIN_POINTS / 2;
    }
    b->strain[b->n_strain++] = (struct strain_point){t, uv};
}

/* ---- stepping ---- */
static void track_isr(struct board *b)
{
    avr_int_table_t *it = &b->avr->interrupts;
    unsigned depth = it->running_ptr;
    while (depth > b->isr_depth && b->isr_depth < 16) { /* entered */
        b->isr_vec[b->isr_depth] = it->running[b->isr_depth]->vector;
        b->isr_entry[b->isr_depth] = b->avr->cycle;
        b->isr_depth++;
    }
    while (depth < b->isr_depth) { /* returned */
        b->isr_depth--;
        uint8_t v = b->isr_vec[b->isr_depth] & 31;
        uint64_t d = b->avr->cycle - b->isr_entry[b->isr_depth];
        if (d > b->isr_max[v])
            b->isr_max[v] = d;
        b->isr_count[v]++;
    }
}

static void track_receiver(struct board *b)
{
    int on = avr_regbit_get(b->avr, b->uart->rxen) != 0;
    if (on == b->rx_on)
        return;
    if (!on) {
        b->deaf_start = b->avr->cycle;
        b->deaf_end = UINT64_MAX;
    } else
        b->deaf_end = b->avr->cycle;
    b->rx_on = on;
}

static int run_until(struct board *b, uint64_t target)
{
    avr_t *avr = b->avr;
    if (avr->cycle < target)
        avr_cycle_timer_register(avr, target - avr->cycle, stop_here, b); /* a sleeping core wakes here, not later */
    while (avr->cycle < target) {
        int state = avr_run(avr);
        b->steps++;
        track_isr(b);
        track_receiver(b);
        /* simavr paces RXC by its own (11-bit) byte time and restarts that on every UBRR write: the harness times
         * the characters itself, so the pump only hands each one over (1 us after it is injected) */
        if (b->uart->cycles_per_byte != UART_PUMP_CYCLES)
            b->uart->cycles_per_byte = UART_PUMP_CYCLES;
        if (state == cpu_Done || state == cpu_Crashed)
            return state;
        if (b->tx_len && avr->cycle >= b->tx_written + CYCLES_PER_BIT)
            flush_tx(b); /* no further character within a bit time: the frame is complete (see FRAME_GAP) */
    }
    if (b->tx_len && avr->cycle >= b->tx_written + CYCLES_PER_BIT)
        flush_tx(b);
    return avr->state;
}

/* ---- input records ---- */
static uint8_t inbuf[65536];
static size_t inlen;

static int lockstep;

/* Run every board up to target. In real time a board whose receiver is off runs on, up to RUN_AHEAD_NS ahead of
 * the wall clock, until it is listening again: nothing that arrives meanwhile could reach it (SPEC 5.6: this firmware
 * is deaf from the end of a sync frame to the end of the cycle's replies), so its replies leave as soon as its sync
 * frame has been emulated, not `lag` after their own times. A frame that arrives for a time the board spent deaf is
 * dropped, as its receiver would have dropped it. */
static int run_board(struct board *b, uint64_t target, uint64_t ahead_limit)
{
    int state = run_until(b, target);
    while (!lockstep && state != cpu_Done && state != cpu_Crashed && !b->rx_on && b->avr->cycle < ahead_limit) {
        uint64_t from = b->avr->cycle;
        state = run_until(b, from + 16 * CYCLES_PER_BIT < ahead_limit ? from + 16 * CYCLES_PER_BIT : ahead_limit);
        b->ran_ahead_cycles += b->avr->cycle - from;
    }
    return state;
}

static int run_all(uint64_t target)
{
    uint64_t ahead_limit = lockstep ? target : ns_to_cycles(mono_ns() + RUN_AHEAD_NS);
    for (int i = 0; i < n_boards; i++) {
        int state = run_board(&boards[i], target, ahead_limit);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "legnet-avr-board: board %d firmware stopped (%s) at cycle %" PRIu64 "\n", i,
                    state == cpu_Done ? "sleep with interrupts off" : "crashed", (uint64_t)boards[i].avr->cycle);
            return -1;
        }
    }
    if (vcd) {
        uint64_t upto = UINT64_MAX;
        for (int i = 0; i < n_boards; i++)
            if (boards[i].avr->cycle < upto)
                upto = boards[i].avr->cycle;
        vcd_flush(upto);
    }
    return 0;
}

static void print_stats(void);

static int handle_input(void)
{
    ssize_t k = read(0, inbuf + inlen, sizeof inbuf - inlen);
    if (k == 0)
        return -1; /* peer closed */
    if (k < 0)
        return errno == EAGAIN || errno == EINTR ? 0 : -1;
    inlen += (size_t)k;
    size_t p = 0;
    for (;;) {
        size_t left = inlen - p;
        if (!left)
            break;
        uint8_t type = inbuf[p];
        if (type == 'Q')
            return -1;
        if (type == 'K') { /* the statistics now ('T', as at the end): the conformance suite reads the key's timing */
            p++;
            print_stats();
            continue;
        }
        if (type == 'P' || type == 'E') { /* peek, for tests: board:u8 addr:u16 len:u8 -> 'p' len:u8 bytes of RAM, or
                                             'e' len:u8 bytes of EEPROM (what persists) */
            if (left < 5)
                break;
            uint8_t bi = inbuf[p + 1], n = inbuf[p + 4];
            uint16_t addr;
            memcpy(&addr, inbuf + p + 2, 2);
            p += 5;
            uint8_t out[2 + 255] = {type == 'P' ? 'p' : 'e', n};
            if (type == 'P') {
                for (int i = 0; i < n; i++)
                    out[2 + i] = bi < n_boards && addr + i < 0x900 ? boards[bi].avr->data[addr + i] : 0;
            } else if (bi < n_boards) {
                avr_eeprom_desc_t d = {.ee = out + 2, .offset = addr, .size = n};
                avr_ioctl(boards[bi].avr, AVR_IOCTL_EEPROM_GET, &d);
            }
            write_all(out, 2u + n);
            continue;
        }
        if (type == 'A') {
            if (left < 9)
                break;
            int64_t t;
            memcpy(&t, inbuf + p + 1, 8);
            p += 9;
            if (!lockstep) {
                bad_input++;
                continue;
            }
            if (run_all(ns_to_cycles(t)) < 0)
                return -2;
            uint8_t done[9] = {'D'};
            memcpy(done + 1, &t, 8);
            write_all(done, sizeof done);
            continue;
        }
        if (type == 'G') { /* one board's radio receiver only: board:u8 t_start:i64 len:u8 data (the medium's) */
            if (left < 11)
                break;
            uint8_t bi = inbuf[p + 1], len = inbuf[p + 10];
            if (left < 11u + len)
                break;
            int64_t t;
            memcpy(&t, inbuf + p + 2, 8);
            if (bi < n_boards && len >= 1 && len <= MAX_FRAME) {
                frames_in++;
                board_receive(&boards[bi], t, inbuf + p + 11, len);
            } else
                bad_input++;
            p += 11u + len;
            continue;
        }
        if (type == 'F') {
            if (left < 10)
                break;
            uint8_t len = inbuf[p + 9];
            if (left < 10u + len)
                break;
            int64_t t;
            memcpy(&t, inbuf + p + 1, 8);
            if (len >= 1 && len <= MAX_FRAME) {
                frames_in++;
                int64_t delay = lockstep ? 0 : mono_ns() - t; /* lock-step: time is the peer's */
                if (delay > delay_max_ns)
                    delay_max_ns = delay;
                unsigned bucket = 0;
                while (delay > delay_bucket_us[bucket] * 1000 && bucket + 1 < N_DELAY_BUCKETS)
                    bucket++;
                delay_hist[bucket]++;
                for (int i = 0; i < n_boards; i++)
                    board_receive(&boards[i], t, inbuf + p + 10, len);
            } else
                bad_input++;
            p += 10u + len;
        } else if (type == 'S') {
            if (left < 14)
                break;
            uint8_t bi = inbuf[p + 1];
            int64_t t;
            int32_t uv;
            memcpy(&t, inbuf + p + 2, 8);
            memcpy(&uv, inbuf + p + 10, 4);
            if (bi < n_boards)
                add_strain(&boards[bi], t, uv);
            else
                bad_input++;
            p += 14;
        } else {
            bad_input++; /* not a record: skip a byte */
            p++;
        }
    }
    memmove(inbuf, inbuf + p, inlen - p);
    inlen -= p;
    return 0;
}

/* ---- setup ---- */
static int parse_hex(const char *s, uint8_t *out, int max)
{
    int n = 0;
    while (s[0] && s[1] && n < max) {
        unsigned v;
        if (sscanf(s, "%2x", &v) != 1)
            return -1;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return s[0] ? -1 : n;
}

static int setup_board(struct board *b, int index, elf_firmware_t *fw, const uint8_t *ee, int ee_len)
{
    b->index = index;
    b->rx_on = 0;
    b->deaf_start = b->deaf_end = 0; /* no deaf interval yet: the receiver is off until the firmware enables it */
    b->avr = avr_make_mcu_by_name("atmega328p");
    if (!b->avr)
        return -1;
    avr_init(b->avr);
    b->avr->log = 0;
    b->avr->frequency = (uint32_t)F_CPU_HZ;
    avr_load_firmware(b->avr, fw);
    b->avr->frequency = (uint32_t)F_CPU_HZ;
    b->avr->avcc = b->avr->aref = b->avr->vcc = 5000; /* the board's 5 V supply; simavr assumes 3.3 V otherwise */
    b->avr->sleep = no_sleep;
    b->avr->log = 0;
    uint32_t flags = 0;
    avr_ioctl(b->avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags); /* no poll usleep, no stdio echo */
    for (avr_io_t *io = b->avr->io_port; io; io = io->next)
        if (io->kind && !strcmp(io->kind, "uart") && io->irq_ioctl_get == AVR_IOCTL_UART_GETIRQ('0'))
            b->uart = (avr_uart_t *)io;
    if (!b->uart)
        return -1;
    b->uart_in = avr_io_getirq(b->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(b->avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, b);
    b->adc_in = avr_io_getirq(b->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
    b->key_lead_min = UINT64_MAX;
    b->key_tail_min = INT64_MAX;
    avr_register_io_write(b->avr, 0xC4 /* UBRR0L */, ubrrl_written, b); /* simavr's own handler still runs (shared) */
    avr_register_io_write(b->avr, IO_TCNT0, shot_armed, b); /* the key's one-shot (simavr's handler still runs) */
    avr_register_io_write(b->avr, IO_GTCCR, gtccr_written, b);
    avr_irq_register_notify(avr_io_getirq(b->avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger, b);
    if (ee_len > 0) {
        avr_eeprom_desc_t d = {.ee = (uint8_t *)ee, .offset = 0, .size = (uint32_t)ee_len};
        avr_ioctl(b->avr, AVR_IOCTL_EEPROM_SET, &d); /* simavr 1.6 returns -1 even when it worked */
        uint8_t check[1024] = {0};
        avr_eeprom_desc_t g = {.ee = check, .offset = 0, .size = (uint32_t)ee_len};
        avr_ioctl(b->avr, AVR_IOCTL_EEPROM_GET, &g);
        if (memcmp(check, ee, (size_t)ee_len) != 0)
            return -1;
    }
    return 0;
}

static void print_stats(void)
{
    uint64_t unkeyed[MAX_BOARDS] = {0};
    for (int i = 0; i < n_boards; i++) { /* and the frames not checked yet that the key did not cover */
        struct board *b = &boards[i];
        unkeyed[i] = b->unkeyed_frames;
        for (unsigned k = 0; k < b->kq_n; k++)
            if (b->kq[k].start < b->avr->cycle && (!b->key_up || b->kq[k].start < b->key_rise))
                unkeyed[i]++;
    }
    char js[8192];
    int n = snprintf(js, sizeof js, "{\"frames_in\":%" PRIu64 ",\"late_inputs\":%" PRIu64 ",\"bad_input\":%" PRIu64
                     ",\"input_delay_max_us\":%" PRId64 ",\"input_delay_us_histogram\":{",
                     frames_in, late_inputs, bad_input, delay_max_ns / 1000);
    for (unsigned k = 0; k < N_DELAY_BUCKETS; k++)
        n += snprintf(js + n, sizeof js - (size_t)n, "%s\"%s%" PRId64 "\":%" PRIu64, k ? "," : "",
                      k + 1 < N_DELAY_BUCKETS ? "<=" : ">", k + 1 < N_DELAY_BUCKETS ? delay_bucket_us[k] : delay_bucket_us[k - 1],
                      delay_hist[k]);
    n += snprintf(js + n, sizeof js - (size_t)n, "},\"boards\":[");
    for (int i = 0; i < n_boards && n < (int)sizeof js - 420; i++) {
        struct board *b = &boards[i];
        n += snprintf(js + n, sizeof js - (size_t)n,
                      "%s{\"frames_out\":%" PRIu64 ",\"adc_conversions\":%" PRIu64 ",\"cycles\":%" PRIu64
                      ",\"rx_isr_max_cycles\":%" PRIu64 ",\"timer_isr_max_cycles\":%" PRIu64 ",\"adc_isr_max_cycles\":%" PRIu64
                      ",\"rx_isr_count\":%" PRIu64 ",\"timer_isr_count\":%" PRIu64 ",\"deaf_drops\":%" PRIu64
                      ",\"ran_ahead_ms\":%" PRIu64 ",\"steps\":%" PRIu64 ",\"key_lead_us_min\":%.2f"
                      ",\"key_lead_us_max\":%.2f,\"unkeyed_frames\":%" PRIu64 ",\"key_lead_min_at_ns\":%" PRId64
                      ",\"key_short_frames\":%" PRIu64 ",\"key_tail_us_min\":%.2f,\"key_hold_us_max\":%.2f"
                      ",\"ubrr_writes\":%" PRIu64 ",\"key_shots\":%" PRIu64 "}",
                      i ? "," : "", b->frames_out, b->adc_conversions, (uint64_t)b->avr->cycle, b->isr_max[18],
                      b->isr_max[11], b->isr_max[21], b->isr_count[18], b->isr_count[11], b->deaf_drops,
                      (uint64_t)(b->ran_ahead_cycles / (F_CPU_HZ / 1000)), b->steps,
                      b->key_lead_min == UINT64_MAX ? 0.0 : b->key_lead_min * 1e6 / F_CPU_HZ, b->key_lead_max * 1e6 / F_CPU_HZ,
                      unkeyed[i], cycles_to_ns(b->key_lead_min_at), b->key_short_frames,
                      b->key_tail_min == INT64_MAX ? 0.0 : b->key_tail_min * 1e6 / F_CPU_HZ,
                      b->key_hold_max * 1e6 / F_CPU_HZ, b->ubrr_writes, b->shots);
    }
    n += snprintf(js + n, sizeof js - (size_t)n, "]}");
    uint8_t hdr[3] = {'T', (uint8_t)(n & 0xff), (uint8_t)(n >> 8)};
    write_all(hdr, 3);
    write_all(js, (size_t)n);
}

static void quiet_logger(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    if (level <= LOG_ERROR) { /* simavr's own errors (a bad ELF, a crashed core) still reach stderr */
        fputs("legnet-avr-board: simavr: ", stderr);
        vfprintf(stderr, format, ap);
    }
}

static void on_signal(int sig) { (void)sig; stopping = 1; }

static int selftest(elf_firmware_t *fw, uint64_t max_cycles)
{
    struct board *b = &boards[0];
    if (setup_board(b, 0, fw, NULL, 0) != 0)
        return 2;
    raw_output = 1; /* UART output straight to stdout */
    for (;;) {
        int state = run_until(b, b->avr->cycle + 100000);
        if (state == cpu_Done || state == cpu_Crashed)
            flush_tx(b);
        if (state == cpu_Done)
            return 0;
        if (state == cpu_Crashed || b->avr->cycle > max_cycles)
            return 1;
    }
}

static void usage(void)
{
    fprintf(stderr, "usage: legnet-avr-board [--boards N] [--lag-us US] [--tick-us US] [--eeprom HEX]... [--vcd FILE] [--crystal-ppm PPM] [--lockstep | --selftest] FIRMWARE.elf\n");
}

int main(int argc, char **argv)
{
    const char *elf = NULL;
    int64_t lag_ns = 2000000; /* legnet/boards/avr.py passes its own */
    int tick_us = 200;
    int self = 0;
    static uint8_t ee[MAX_BOARDS][1024];
    int ee_len[MAX_BOARDS] = {0};
    int n_ee = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--boards") && i + 1 < argc)
            n_boards = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--lag-us") && i + 1 < argc)
            lag_ns = (int64_t)atol(argv[++i]) * 1000;
        else if (!strcmp(argv[i], "--crystal-ppm") && i + 1 < argc) {
            double ppm = atof(argv[++i]);
            if (ppm < -20000 || ppm > 20000) {
                fprintf(stderr, "legnet-avr-board: --crystal-ppm: -20000..20000\n");
                return 2;
            }
            ns_per_cycle = 1e9 / F_CPU_HZ / (1.0 + ppm * 1e-6);
        } else if (!strcmp(argv[i], "--tick-us") && i + 1 < argc)
            tick_us = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--eeprom") && i + 1 < argc) {
            if (n_ee >= MAX_BOARDS || (ee_len[n_ee] = parse_hex(argv[++i], ee[n_ee], 1024)) < 0) {
                fprintf(stderr, "legnet-avr-board: --eeprom: expected hex bytes\n");
                return 2;
            }
            n_ee++;
        } else if (!strcmp(argv[i], "--vcd") && i + 1 < argc) {
            vcd = fopen(argv[++i], "w");
            if (!vcd) {
                fprintf(stderr, "legnet-avr-board: --vcd %s: %s\n", argv[i], strerror(errno));
                return 2;
            }
        } else if (!strcmp(argv[i], "--selftest"))
            self = 1;
        else if (!strcmp(argv[i], "--lockstep"))
            lockstep = 1;
        else if (argv[i][0] == '-') {
            usage();
            return 2;
        } else
            elf = argv[i];
    }
    if (!elf || n_boards < 1 || n_boards > MAX_BOARDS || tick_us < 10 || lag_ns < 0) {
        usage();
        return 2;
    }
    if (access(elf, R_OK) != 0) {
        fprintf(stderr, "legnet-avr-board: %s: %s\n", elf, strerror(errno));
        return 2;
    }
    avr_global_logger_set(quiet_logger);
    static elf_firmware_t fw;
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "legnet-avr-board: %s: not an AVR ELF\n", elf);
        return 2;
    }
    if (self)
        return selftest(&fw, 16000000ULL * 60);

    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    t0_ns = lockstep ? 0 : mono_ns();
    for (int i = 0; i < n_boards; i++) {
        if (setup_board(&boards[i], i, &fw, i < n_ee ? ee[i] : NULL, i < n_ee ? ee_len[i] : 0) != 0) {
            fprintf(stderr, "legnet-avr-board: could not set up board %d\n", i);
            return 2;
        }
    }
    if (!lockstep)
        fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);
    uint8_t ready[10] = {'R', (uint8_t)n_boards};
    memcpy(ready + 2, &t0_ns, 8);
    if (vcd)
        vcd_header(n_boards);
    write_all(ready, sizeof ready);

    int rc = 0;
    struct pollfd pfd = {.fd = 0, .events = POLLIN};
    while (!stopping) {
        if (lockstep) {
            int r = handle_input(); /* blocking: time moves only when the peer says so */
            if (r == -2)
                rc = 3;
            if (r < 0)
                break;
            continue;
        }
        if (run_all(ns_to_cycles(mono_ns() - lag_ns)) < 0) {
            rc = 3;
            break;
        }
        struct timespec tick = {0, (long)tick_us * 1000L};
        if (ppoll(&pfd, 1, &tick, NULL) > 0) {
            if (handle_input() < 0)
                break;
        }
    }
    if (vcd) {
        vcd_flush(UINT64_MAX);
        fclose(vcd);
    }
    print_stats();
    return rc;
}
