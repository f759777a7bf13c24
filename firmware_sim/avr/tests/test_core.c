/* Unit tests of the firmware's protocol logic (slave_core.c). The same file runs on the host (gcc) and on the emulated
 * ATmega328P (avr-gcc, `legnet-avr-board --selftest`): it prints one line per failure and "DONE <passed> <failed>".
 * tests/test_avr_firmware.py runs both. */
#include <stdio.h>

#include "check.h"
#include "slave_core.h"

#if defined(__AVR__)
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
static int uart_putchar(char c, FILE *f)
{
    (void)f;
    while (!(UCSR0A & _BV(UDRE0)))
        ;
    UDR0 = (uint8_t)c;
    return 0;
}
static FILE uart_out = FDEV_SETUP_STREAM(uart_putchar, NULL, _FDEV_SETUP_WRITE);
#endif

/* what the core asked to persist */
static uint8_t persisted_offset;
static uint16_t persisted_value;
static uint8_t persisted_size;
static unsigned persist_calls;
void lg_hal_persist(uint8_t offset, uint16_t value, uint8_t size)
{
    persisted_offset = offset;
    persisted_value = value;
    persisted_size = size;
    persist_calls++;
}

#define CHAR_T LG_TICKS(LEGNET_CHAR_NS)
#define PERIOD_T LG_PERIOD_TICKS

static struct lg_slave s;

static void setup(uint8_t address)
{
    struct lg_persist p = {.address = address, .calibrated = 1, .factory_offset = 64};
    lg_init(&s, &p);
}

static uint8_t sync_frame(lg_ticks_t latch, uint8_t seq, uint8_t mgmt_byte, uint16_t adc);

/* the master's lead-in (SPEC 8.1): two syncs before the one at `latch` with SEQ `seq`, so that one is answered */
static void lead_in(lg_ticks_t latch, uint8_t seq)
{
    for (uint8_t i = LEGNET_LOCK_SYNCS - 1; i >= 1; i--)
        sync_frame(latch - i * LG_PERIOD_TICKS, (uint8_t)((seq + 64 - i) % 64), LEGNET_IDLE, 512);
}

/* a sync frame whose SYNC stop bit ends at `latch`; returns the result of its last character */
static uint8_t sync_frame(lg_ticks_t latch, uint8_t seq, uint8_t mgmt_byte, uint16_t adc)
{
    uint8_t r = LG_RX_NOTHING;
    for (uint8_t i = 0; i < LEGNET_PREAMBLE_CHARS; i++)
        lg_on_char(&s, LEGNET_PREAMBLE_BYTE, 0, latch - (LEGNET_PREAMBLE_CHARS - i) * CHAR_T);
    r = lg_on_char(&s, LEGNET_SYNC, 0, latch);
    if (r != LG_RX_SYNC)
        return 0xee;
    lg_on_adc(&s, adc);
    lg_on_char(&s, lg_encode(seq), 0, latch + CHAR_T);
    r = lg_on_char(&s, mgmt_byte, 0, latch + 2 * CHAR_T);
    if (r == LG_RX_FRAME || r == LG_RX_IGNORED)
        lg_mgmt(&s);
    return r;
}

static void test_code_tables(void)
{
    unsigned data = 0, control = 0, invalid = 0;
    for (unsigned b = 0; b < 256; b++) {
        uint8_t d = lg_decode((uint8_t)b);
        if (d < 64) {
            data++;
            CHECK(lg_encode(d) == b);
        } else if (d == LEGNET_DECODE_INVALID)
            invalid++;
        else
            control++;
    }
    CHECK(data == 64 && control == 6 && invalid == 256 - 70); /* SPEC 3.2-3.3: C(8,4) = 70 codewords */
    CHECK(lg_decode(LEGNET_SYNC) == LEGNET_SYM_SYNC && lg_decode(LEGNET_IDLE) == LEGNET_SYM_IDLE);
}

static void test_crc12(void)
{
    static const uint8_t kat[] = LEGNET_CRC12_KAT_SYMBOLS;
    CHECK(lg_crc12(kat, sizeof kat, LEGNET_CRC12_INIT) == LEGNET_CRC12_KAT);
    uint8_t flipped[sizeof kat];
    for (uint8_t i = 0; i < sizeof kat; i++) { /* every single-bit error is caught (SPEC 6.5) */
        for (uint8_t bit = 0; bit < 6; bit++) {
            for (uint8_t k = 0; k < sizeof kat; k++)
                flipped[k] = kat[k];
            flipped[i] ^= (uint8_t)(1 << bit);
            CHECK(lg_crc12(flipped, sizeof kat, LEGNET_CRC12_INIT) != LEGNET_CRC12_KAT);
        }
    }
}

static void test_convert(void)
{
    uint8_t v = 0xff;
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE, 4096, 64, &v) == LEGNET_SAMPLE_OK && v == 4); /* zero strain: the offset */
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE + 80, 4096, 64, &v) == LEGNET_SAMPLE_OK && v == 14); /* 10 counts */
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE + 80, 8192, 64, &v) == LEGNET_SAMPLE_OK && v == 24);  /* gain 2.0 */
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE + 84, 4096, 0, &v) == LEGNET_SAMPLE_OK && v == 11);   /* 10.5 rounds up */
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE - 40, 4096, 64, &v) == LEGNET_SAMPLE_SAT_LOW);
    CHECK(lg_convert(1000, 4096, 64, &v) == LEGNET_SAMPLE_SAT_HIGH);
    CHECK(lg_convert(0, 4096, 0x7fff, &v) == LEGNET_SAMPLE_SAT_LOW);     /* the converter clipped */
    CHECK(lg_convert(1023, 4096, 0x8000, &v) == LEGNET_SAMPLE_SAT_HIGH);
    CHECK(lg_convert(LG_BOARD_ADC_ZERO_CODE, 4096, (uint16_t)-32, &v) == LEGNET_SAMPLE_SAT_LOW); /* -2 counts */
}

static void test_cycle_and_slots(void)
{
    setup(3);
    lg_ticks_t t = 1000000;
    lead_in(t, 9);
    CHECK(sync_frame(t, 9, LEGNET_IDLE, LG_BOARD_ADC_ZERO_CODE) == LG_RX_FRAME);
    CHECK(s.plan.n_tx == 1 && s.plan.tx[0].kind == LG_TX_SAMPLE);
    CHECK(s.plan.tx[0].delay == LG_TICKS(1150000UL)); /* slot 3 (SPEC 5.3) */
    CHECK(s.plan.tx[0].data[0] == lg_encode(4));
    CHECK(s.plan.rx_on_delay == LG_TICKS(LEGNET_COLLECT_DELAY_NS));
    /* test pattern (SPEC 7.5) */
    s.mode = LEGNET_MODE_TEST_PATTERN;
    CHECK(sync_frame(t + PERIOD_T, 10, LEGNET_IDLE, 0) == LG_RX_FRAME);
    CHECK(s.plan.n_tx == 1 && s.plan.tx[0].data[0] == lg_encode((5 * 10 + 13 * 3 + 7) & 63));
    /* a corrupted SEQ: the flywheel (SPEC 4.3) */
    lg_on_char(&s, LEGNET_SYNC, 0, t + 2 * PERIOD_T);
    lg_on_char(&s, 0x00, 0, t + 2 * PERIOD_T + CHAR_T); /* SEQ is no codeword */
    CHECK(lg_on_char(&s, LEGNET_IDLE, 0, t + 2 * PERIOD_T + 2 * CHAR_T) == LG_RX_FRAME);
    lg_mgmt(&s);
    CHECK(s.plan.n_tx == 1 && s.plan.tx[0].data[0] == lg_encode((5 * 11 + 13 * 3 + 7) & 63));
    /* IDLE: no sample (SPEC 7.6) */
    s.mode = LEGNET_MODE_IDLE;
    CHECK(sync_frame(t + 3 * PERIOD_T, 12, LEGNET_IDLE, 0) == LG_RX_FRAME && s.plan.n_tx == 0);
    /* not calibrated (SPEC 6.7) */
    s.mode = LEGNET_MODE_RUN;
    s.calibrated = 0;
    CHECK(sync_frame(t + 4 * PERIOD_T, 13, LEGNET_IDLE, 600) == LG_RX_FRAME && s.plan.tx[0].data[0] == LEGNET_NOT_CALIBRATED);
}

static void test_truncated_and_missed(void)
{
    setup(0);
    lg_ticks_t t = 5000000;
    lead_in(t, 1);
    CHECK(sync_frame(t, 1, LEGNET_IDLE, 512) == LG_RX_FRAME);
    /* SYNC, then SEQ too late (over 1.5 characters after SYNC): no frame (SPEC 5.7) */
    t += PERIOD_T;
    CHECK(lg_on_char(&s, LEGNET_SYNC, 0, t) == LG_RX_SYNC);
    CHECK(lg_on_char(&s, lg_encode(2), 0, t + 2 * CHAR_T) == LG_RX_NOTHING);
    CHECK(lg_on_char(&s, LEGNET_IDLE, 0, t + 3 * CHAR_T) == LG_RX_NOTHING);
    /* a framing error on SYNC is not a SYNC (SPEC 3.4) */
    uint16_t errors = s.rx_errors;
    CHECK(lg_on_char(&s, LEGNET_SYNC, 1, t + 3 * PERIOD_T / 2) == LG_RX_NOTHING && s.rx_errors == errors + 1);
    /* five cycles without sync: counted at the next one (SPEC 9.3) */
    uint16_t missed = s.syncs_missed;
    CHECK(sync_frame(t + 5 * PERIOD_T, 7, LEGNET_IDLE, 512) == LG_RX_FRAME); /* counted from the last accepted */
    CHECK(s.syncs_missed == missed + 5 && s.plan.n_tx == 1);
}

static uint8_t request_byte(const uint8_t *sym, uint8_t i) { return lg_encode(sym[i]); }

static void test_management(void)
{
    setup(2);
    lg_ticks_t t = 1000000;
    uint8_t seq = 0;
    lead_in(t, 0);
    CHECK(sync_frame(t, seq++, LEGNET_IDLE, 512) == LG_RX_FRAME);
    /* WRITE CAL_3 = 0xbeef, one symbol per cycle (SPEC 6.3, 6.5) */
    uint8_t req[7] = {(2 << 2) | LEGNET_OP_WRITE, LEGNET_REG_CAL_0 + 3, 0xb, (0xbeef >> 6) & 63, 0xbeef & 63, 0, 0};
    uint16_t crc = lg_crc12(req, 5, 0);
    req[5] = (uint8_t)(crc >> 6);
    req[6] = crc & 63;
    for (uint8_t i = 0; i < 7; i++) {
        t += PERIOD_T;
        CHECK(sync_frame(t, seq++, request_byte(req, i), 512) == LG_RX_FRAME);
        CHECK(s.plan.n_tx == 1); /* samples go on meanwhile (SPEC 9.2) */
    }
    CHECK(s.cal[3] == 0xbeef && persist_calls == 1 && persisted_offset == LG_EE_CAL + 6 && persisted_value == 0xbeef
          && persisted_size == 2);
    uint16_t after;
    CHECK(lg_write_register(&s, LEGNET_REG_CALIBRATED, 0, &after) == LEGNET_STATUS_OK && persisted_offset == LG_EE_CALIBRATED
          && persisted_size == 1); /* one byte: the factory offset follows it */
    lg_write_register(&s, LEGNET_REG_CALIBRATED, 1, &after);
    /* the response: 7 symbols in the management slot of the next 7 cycles (SPEC 6.4) */
    uint8_t resp[7];
    for (uint8_t i = 0; i < 7; i++) {
        t += PERIOD_T;
        CHECK(sync_frame(t, seq++, LEGNET_IDLE, 512) == LG_RX_FRAME);
        CHECK(s.plan.n_tx == 2 && s.plan.tx[1].kind == LG_TX_MGMT && s.plan.tx[1].delay == LG_TICKS(LEGNET_MGMT_SLOT_DELAY_NS));
        resp[i] = lg_decode(s.plan.tx[1].data[0]);
    }
    CHECK(resp[0] == ((2 << 2) | LEGNET_STATUS_OK) && resp[1] == LEGNET_REG_CAL_0 + 3);
    CHECK(((uint16_t)resp[2] << 12 | (uint16_t)resp[3] << 6 | resp[4]) == 0xbeef);
    CHECK(lg_crc12(resp, 5, 0) == ((uint16_t)resp[5] << 6 | resp[6]));
    t += PERIOD_T;
    CHECK(sync_frame(t, seq++, LEGNET_IDLE, 512) == LG_RX_FRAME && s.plan.n_tx == 1); /* and then nothing */
    /* a bad CRC: discarded and counted (SPEC 6.5) */
    uint16_t errs = s.mgmt_errors;
    req[6] ^= 1;
    for (uint8_t i = 0; i < 7; i++) {
        t += PERIOD_T;
        sync_frame(t, seq++, request_byte(req, i), 512);
    }
    CHECK(s.mgmt_errors == errs + 1);
    for (uint8_t i = 0; i < 8; i++) {
        t += PERIOD_T;
        sync_frame(t, seq++, LEGNET_IDLE, 512);
        CHECK(s.plan.n_tx == 1);
    }
    /* register checks (SPEC 6.7) */
    uint16_t v;
    CHECK(lg_write_register(&s, LEGNET_REG_MODE, 3, &v) == LEGNET_STATUS_BAD_COMMAND && v == LEGNET_MODE_RUN);
    CHECK(lg_write_register(&s, LEGNET_REG_FIRMWARE_ID, 1, &v) == LEGNET_STATUS_READ_ONLY && v == LG_FIRMWARE_ID);
    CHECK(lg_write_register(&s, LEGNET_REG_ADC_GAIN, 0, &v) == LEGNET_STATUS_BAD_COMMAND && v == 4096);
    CHECK(lg_write_register(&s, LEGNET_REG_SLOT, LEGNET_N_SLAVES, &v) == LEGNET_STATUS_BAD_COMMAND);
    CHECK(lg_read_register(&s, 0x0e, &v) == LEGNET_STATUS_BAD_REGISTER);
    CHECK(lg_read_register(&s, LEGNET_REG_RESETS, &v) == LEGNET_STATUS_OK && v == 0);
    CHECK(lg_write_register(&s, LEGNET_REG_RESETS, 5, &v) == LEGNET_STATUS_READ_ONLY);
    CHECK(lg_read_register(&s, 0x3f, &v) == LEGNET_STATUS_BAD_REGISTER);
    CHECK(lg_read_register(&s, LEGNET_REG_PROTOCOL_VERSION, &v) == LEGNET_STATUS_OK && v == LEGNET_PROTOCOL_VERSION);
}

static void test_network_identity(void)
{
    /* the SEQ permutation (SPEC 4.5): protocol/identity.py's test vector */
    static const uint8_t kat[] = LEGNET_SEQ_WHITENING_KAT;
    uint8_t w[64];
    legnet_seq_whitening(LEGNET_SEQ_WHITENING_KAT_NETWORK, w);
    uint8_t same = 1;
    for (uint8_t i = 0; i < sizeof kat; i++)
        same &= w[i] == kat[i];
    CHECK(same);
    legnet_seq_whitening(LEGNET_NETWORK_ID, w);
    same = 1;
    for (uint8_t i = 0; i < 64; i++)
        same &= w[i] == LEGNET_READ_BYTE(&LEGNET_SEQ_WHITENING[i]);
    CHECK(same);
    /* the CRC's initial value is the network (SPEC 6.5): another network's message never checks */
    static const uint8_t msg[] = LEGNET_CRC12_KAT_SYMBOLS;
    CHECK(lg_crc12(msg, sizeof msg, 5) != lg_crc12(msg, sizeof msg, 0));

    /* the lock (SPEC 5.9): LEGNET_LOCK_SYNCS syncs in step before the first reply; then one out of step is foreign */
    struct lg_persist p = {.address = 1, .calibrated = 1, .factory_offset = 64, .network_id = 7};
    lg_init(&s, &p);
    uint16_t v;
    CHECK(lg_read_register(&s, LEGNET_REG_NETWORK_ID, &v) == LEGNET_STATUS_OK && v == 7);
    legnet_seq_whitening(7, w);
    lg_ticks_t t = 2000000;
    enum { L = LEGNET_LOCK_SYNCS, N = LEGNET_LOCK_SYNCS + 2 };
    uint8_t got[N], ok = 1;
    for (uint8_t k = 0; k < N; k++) {
        /* sync_frame sends its seq argument as the data symbol: the whitened SEQ, as network 7's master sends it */
        got[k] = sync_frame(t + k * PERIOD_T, w[(20 + k) % 64], LEGNET_IDLE, 512) == LG_RX_FRAME;
    }
    for (uint8_t k = 0; k < N; k++)
        ok &= got[k] == (k >= L - 1);
    CHECK(ok);
    CHECK(sync_frame(t + N * PERIOD_T, w[40], LEGNET_IDLE, 512) == LG_RX_IGNORED && s.foreign_syncs == 1);
    CHECK(sync_frame(t + (N + 1) * PERIOD_T, w[(20 + N + 1) % 64], LEGNET_IDLE, 512) == LG_RX_FRAME); /* ours, in step */
    CHECK(s.syncs_missed == 1); /* our own master's sync of t + N P never came: the foreign one does not stand in */
    /* acquiring, a stream that misses a cycle starts over: L - 1 in step, a gap, L - 1 in step again are not a lock */
    lg_init(&s, &p);
    uint8_t early = 0;
    for (uint8_t k = 0; k < 2 * L; k++) {
        if (k == L - 1)
            continue; /* the missing cycle */
        early += sync_frame(t + k * PERIOD_T, w[(20 + k) % 64], LEGNET_IDLE, 512) == LG_RX_FRAME;
    }
    CHECK(early == 1); /* only the sync at k = 2L - 1, the L-th in step after the gap */
    /* network 0's SEQs, read with network 7's permutation, do not count up: never locked */
    lg_init(&s, &p);
    uint8_t replies = 0;
    for (uint8_t k = 0; k < 12; k++)
        replies += sync_frame(t + k * PERIOD_T, k, LEGNET_IDLE, 512) == LG_RX_FRAME;
    CHECK(replies == 0);
}

static void test_drift(void)
{
    /* a slave whose oscillator runs 0.3 % fast sees the master's period 0.3 % long in its ticks: it stretches its
     * slot delays to match (SPEC 5.5) */
    setup(5);
    lg_ticks_t t = 1000000;
    uint32_t period = PERIOD_T + PERIOD_T * 3 / 1000;
    for (uint16_t i = 0; i < 300; i++) {
        t += period;
        sync_frame(t, i & 63, LEGNET_IDLE, 512);
    }
    uint32_t nominal = LG_TICKS(1610000UL); /* slot 5 */
    uint32_t want = nominal + nominal * 3 / 1000;
    CHECK(s.plan.tx[0].delay + 8 > want && s.plan.tx[0].delay < want + 8);
    CHECK(s.syncs_missed == 0);
}

static void test_frame_restart_and_completes_answer(void)
{
    /* SPEC 4.2: PRE read as SYNC one character early; the real SYNC restarts the frame and its conversion */
    setup(1);
    lg_ticks_t t = 1000000;
    lead_in(t, 4);
    CHECK(lg_on_char(&s, LEGNET_SYNC, 0, t - CHAR_T) == LG_RX_SYNC); /* the preamble hit */
    lg_on_adc(&s, 100);
    CHECK(lg_on_char(&s, LEGNET_SYNC, 0, t) == LG_RX_SYNC && s.latch == t && s.adc_pending && !s.adc_done);
    lg_on_adc(&s, 600);
    lg_on_char(&s, lg_encode(4), 0, t + CHAR_T);
    CHECK(lg_completes_answer(&s, t + 2 * CHAR_T));
    CHECK(!lg_completes_answer(&s, t + 4 * CHAR_T)); /* too late: the frame would be cut (SPEC 5.7) */
    CHECK(lg_on_char(&s, LEGNET_IDLE, 0, t + 2 * CHAR_T) == LG_RX_FRAME);
    lg_mgmt(&s);
    uint8_t v = 0;
    CHECK(lg_convert(600, 4096, 64, &v) == LEGNET_SAMPLE_OK); /* the second conversion, not the first (SAT_LOW) */
    CHECK(s.plan.latch == t && s.plan.tx[0].delay == LG_TICKS(690000UL) && s.plan.tx[0].data[0] == lg_encode(v));
    CHECK(!lg_completes_answer(&s, t + 3 * CHAR_T)); /* hunting again */
}

static void test_unprovisioned(void)
{
    /* a blank EEPROM: listens, never transmits, not even after a broadcast SLOT write (board.h) */
    struct lg_persist p = {.address = LG_UNPROVISIONED, .calibrated = 1};
    lg_init(&s, &p);
    lg_ticks_t t = 1000000;
    uint8_t seq = 0;
    lead_in(t, 0);
    uint8_t req[7] = {(LEGNET_BROADCAST << 2) | LEGNET_OP_WRITE, LEGNET_REG_SLOT, 0, 0, 2, 0, 0};
    uint16_t crc = lg_crc12(req, 5, 0);
    req[5] = (uint8_t)(crc >> 6);
    req[6] = crc & 63;
    CHECK(sync_frame(t, seq++, LEGNET_IDLE, 512) == LG_RX_FRAME && s.plan.n_tx == 0);
    for (uint8_t i = 0; i < 7; i++) {
        t += PERIOD_T;
        sync_frame(t, seq++, request_byte(req, i), 512);
    }
    for (uint8_t i = 0; i < 3; i++) {
        t += PERIOD_T;
        CHECK(sync_frame(t, seq++, LEGNET_IDLE, 512) == LG_RX_FRAME && s.plan.n_tx == 0);
    }
    CHECK(s.slot == LG_UNPROVISIONED && s.mgmt_requests == 1);
}

/* a request of n symbols (the CRC-12 appended when crc is set), one per cycle from *t on, then IDLE */
static void send(lg_ticks_t *t, uint8_t *seq, uint8_t *req, uint8_t n, uint8_t crc)
{
    if (crc) {
        uint16_t c = lg_crc12(req, (uint8_t)(n - 2), s.network_id);
        req[n - 2] = (uint8_t)(c >> 6);
        req[n - 1] = c & 63;
    }
    for (uint8_t i = 0; i < n; i++) {
        *t += PERIOD_T;
        sync_frame(*t, (*seq)++, lg_encode(req[i]), 512);
    }
    *t += PERIOD_T;
    sync_frame(*t, (*seq)++, LEGNET_IDLE, 512);
}

static void test_edges(void)
{
    uint16_t v = 0;
    setup(2);
    /* every register reads (SPEC 6.7) */
    static const uint8_t regs[] = {LEGNET_REG_ADC_OFFSET, LEGNET_REG_STATUS, LEGNET_REG_SYNCS_MISSED, LEGNET_REG_RX_ERRORS,
                                   LEGNET_REG_MGMT_ERRORS, LEGNET_REG_FOREIGN_SYNCS};
    for (uint8_t i = 0; i < sizeof regs; i++)
        CHECK(lg_read_register(&s, regs[i], &v) == LEGNET_STATUS_OK);
    CHECK(lg_write_register(&s, 0x0e, 1, &v) == LEGNET_STATUS_BAD_REGISTER);
    CHECK(lg_write_register(&s, LEGNET_REG_MODE, LEGNET_MODE_IDLE, &v) == LEGNET_STATUS_OK && s.mode == LEGNET_MODE_IDLE);
    CHECK(lg_write_register(&s, LEGNET_REG_SLOT, 4, &v) == LEGNET_STATUS_OK && s.slot == 4);
    CHECK(lg_write_register(&s, LEGNET_REG_ADC_GAIN, 5000, &v) == LEGNET_STATUS_OK && s.gain == 5000);
    CHECK(lg_write_register(&s, LEGNET_REG_ADC_OFFSET, 0xfff0, &v) == LEGNET_STATUS_OK && s.offset == 0xfff0);
    CHECK(lg_write_register(&s, LEGNET_REG_CALIBRATED, 2, &v) == LEGNET_STATUS_BAD_COMMAND);

    /* management paths over the air (SPEC 6.2-6.6) */
    setup(2);
    lg_ticks_t t = 1000000;
    uint8_t seq = 0;
    lead_in(t, 0);
    sync_frame(t, seq++, LEGNET_IDLE, 512);
    uint8_t req[7] = {(LEGNET_BROADCAST << 2) | LEGNET_OP_WRITE, LEGNET_REG_ADC_GAIN, 0, 1, 0, 0, 0}; /* gain 64 */
    send(&t, &seq, req, 7, 1);
    CHECK(s.gain == 64 && !s.resp_active); /* a broadcast acts, unanswered */
    uint8_t other[4] = {(7 << 2) | LEGNET_OP_READ, LEGNET_REG_MODE, 0, 0};
    send(&t, &seq, other, 4, 1);
    CHECK(!s.resp_active); /* another unit's */
    uint8_t rd[4] = {(2 << 2) | LEGNET_OP_READ, LEGNET_REG_MODE, 0, 0};
    send(&t, &seq, rd, 4, 1);
    CHECK(s.resp_active && (s.resp[0] & 3) == LEGNET_STATUS_OK);
    for (uint8_t i = 0; i < 8; i++) {
        t += PERIOD_T;
        sync_frame(t, seq++, LEGNET_IDLE, 512);
    }
    uint8_t reserved[4] = {(2 << 2) | 2, LEGNET_REG_MODE, 0, 0};
    send(&t, &seq, reserved, 4, 1);
    CHECK(s.resp_active && (s.resp[0] & 3) == LEGNET_STATUS_BAD_COMMAND);
    for (uint8_t i = 0; i < 8; i++) {
        t += PERIOD_T;
        sync_frame(t, seq++, LEGNET_IDLE, 512);
    }
    uint16_t errors = s.mgmt_errors;
    uint8_t wide[7] = {(2 << 2) | LEGNET_OP_WRITE, LEGNET_REG_CAL_0, 16, 0, 0, 0, 0}; /* more than 16 bits */
    send(&t, &seq, wide, 7, 1);
    CHECK(s.mgmt_errors == errors + 1);
    send(&t, &seq, rd, 2, 0); /* cut short by IDLE: truncated */
    CHECK(s.mgmt_errors == errors + 2);
    t += PERIOD_T;
    sync_frame(t, seq++, lg_encode(rd[0]), 512);
    t += PERIOD_T;
    sync_frame(t, seq++, 0x00, 512); /* a non-codeword in MGMT: lost, counted */
    CHECK(s.mgmt_errors == errors + 3 && s.need_idle);
    t += PERIOD_T;
    sync_frame(t, seq++, lg_encode(rd[0]), 512); /* ignored until an IDLE */
    CHECK(s.mgmt_len == 0);
    t += PERIOD_T;
    sync_frame(t, seq++, LEGNET_SYNC, 512); /* a control symbol in MGMT: lost */

    /* sample statuses: saturation and a conversion that never finished (SPEC 7.2-7.3) */
    s.mode = LEGNET_MODE_RUN;
    s.slot = 2;
    s.gain = 4096;
    t += PERIOD_T;
    CHECK(sync_frame(t, seq++, LEGNET_IDLE, 0) == LG_RX_FRAME && s.plan.tx[0].data[0] == LEGNET_SAT_LOW);
    t += PERIOD_T;
    CHECK(sync_frame(t, seq++, LEGNET_IDLE, 1023) == LG_RX_FRAME && s.plan.tx[0].data[0] == LEGNET_SAT_HIGH);
    t += PERIOD_T;
    lg_on_char(&s, LEGNET_SYNC, 0, t);
    lg_on_char(&s, lg_encode(seq++), 0, t + CHAR_T); /* no lg_on_adc */
    CHECK(lg_on_char(&s, LEGNET_IDLE, 0, t + 2 * CHAR_T) == LG_RX_FRAME && s.plan.tx[0].data[0] == LEGNET_ADC_FAULT);
    lg_mgmt(&s);
    lg_on_adc(&s, 512); /* it finished late */
    lg_on_adc(&s, 7);   /* none pending: ignored */
    CHECK(s.adc_done && s.adc_raw == 512);

    /* the lock: a stall longer than the hold acquires again; a corrupted SEQ cannot lock (SPEC 5.9) */
    t += (LEGNET_LOCK_HOLD_CYCLES + 2) * PERIOD_T;
    CHECK(sync_frame(t, seq, LEGNET_IDLE, 512) == LG_RX_IGNORED && !s.lock.locked);
    t += PERIOD_T;
    lg_on_char(&s, LEGNET_SYNC, 0, t);
    lg_on_char(&s, 0x00, 0, t + CHAR_T);
    CHECK(lg_on_char(&s, LEGNET_IDLE, 0, t + 2 * CHAR_T) == LG_RX_IGNORED);
    lg_mgmt(&s);

    /* drift: a stall is not an oscillator error; the correction is clamped at 1 % (SPEC 5.5) */
    setup(1);
    t = 1000000;
    lead_in(t, 0);
    sync_frame(t, 0, LEGNET_IDLE, 512);
    t += PERIOD_T + PERIOD_T / 40; /* 2.5 % late: ignored */
    sync_frame(t, 1, LEGNET_IDLE, 512);
    CHECK(s.rate_q16 == 0);
    for (uint16_t i = 0; i < 400; i++) {
        t += PERIOD_T + PERIOD_T / 80; /* 1.25 % slow: clamped */
        sync_frame(t, (uint8_t)((i + 2) & 63), LEGNET_IDLE, 512);
    }
    CHECK(s.rate_q16 == 655);
    setup(1);
    t = 1000000;
    lead_in(t, 0);
    sync_frame(t, 0, LEGNET_IDLE, 512);
    for (uint16_t i = 0; i < 400; i++) {
        t += PERIOD_T - PERIOD_T / 80;
        sync_frame(t, (uint8_t)((i + 1) & 63), LEGNET_IDLE, 512);
    }
    CHECK(s.rate_q16 == -655);
}

int main(void)
{
#if defined(__AVR__)
    UBRR0 = LG_UBRR;
    UCSR0B = _BV(TXEN0);
    stdout = &uart_out;
#endif
    test_code_tables();
    test_crc12();
    test_convert();
    test_cycle_and_slots();
    test_truncated_and_missed();
    test_management();
    test_network_identity();
    test_drift();
    test_frame_restart_and_completes_answer();
    test_unprovisioned();
    test_edges();
#if defined(__AVR__)
    printf_P(PSTR("DONE %u %u\n"), passed, failed);
#else
    printf("DONE %u %u\n", passed, failed);
#endif
#if defined(__AVR__)
    while (!(UCSR0A & _BV(TXC0)) && !(UCSR0A & _BV(UDRE0)))
        ;
    cli();
    sleep_cpu(); /* the emulator stops here */
#endif
    return failed != 0;
}
