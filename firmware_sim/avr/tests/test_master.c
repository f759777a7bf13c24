/* Unit tests of the master's protocol logic (master_core.c) on the host: prints one line per failure and
 * "DONE <passed> <failed>" (make test). The differential test against legnet/master.py is tests/test_avr_master.py. */
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "master_core.h"

static struct lgm_master m;

/* the host side: decode every frame waiting for the host line into bodies (type first, CRC checked and removed) */
static uint8_t bodies[512][LGM_MAX_BODY];
static uint8_t body_len[512];
static int n_bodies, bad_bodies;

static void drain(void)
{
    uint8_t chunk[256], dec[256], byte;
    unsigned n = 0;
    n_bodies = bad_bodies = 0;
    while (lgm_host_pop(&m, &byte)) {
        if (byte) {
            chunk[n++] = byte;
            continue;
        }
        if (n == 0)
            continue; /* an empty chunk: the delimiter the master sends at power-up */
        int16_t d = lgm_cobs_decode(chunk, (uint8_t)n, dec);
        n = 0;
        if (d < 3 || lgm_crc16(dec, (uint8_t)(d - 2)) != (uint16_t)(dec[d - 2] | dec[d - 1] << 8) || n_bodies == 512) {
            bad_bodies++;
            continue;
        }
        memcpy(bodies[n_bodies], dec, (size_t)(d - 2));
        body_len[n_bodies++] = (uint8_t)(d - 2);
    }
}

static const uint8_t *find(uint8_t type, int nth)
{
    for (int i = 0; i < n_bodies; i++)
        if (bodies[i][0] == type && nth-- == 0)
            return bodies[i];
    return 0;
}

static uint32_t u32(const uint8_t *p);
static const uint8_t *find_cycle(uint32_t k)
{
    for (int i = 0; i < n_bodies; i++)
        if (bodies[i][0] == LGM_T_CYCLE && u32(bodies[i] + 1) == k)
            return bodies[i];
    return 0;
}

static void host_send(const uint8_t *body, uint8_t n)
{
    uint8_t b[LGM_MAX_BODY + 2], enc[LGM_MAX_CHUNK + 1];
    memcpy(b, body, n);
    uint16_t crc = lgm_crc16(b, n);
    b[n] = (uint8_t)crc;
    b[n + 1] = (uint8_t)(crc >> 8);
    uint8_t len = lgm_cobs_encode(b, (uint8_t)(n + 2), enc);
    for (uint8_t i = 0; i < len; i++)
        lgm_host_rx(&m, enc[i]);
    lgm_host_rx(&m, 0);
}

static uint16_t slot_word(const uint8_t *rec, int slot) { return (uint16_t)(rec[7 + 2 * slot] | rec[8 + 2 * slot] << 8); }
static uint32_t u32(const uint8_t *p) { return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24; }

#define T_FIRST 100000u
#define SLOT_T(i) ((int32_t)LGM_TICKS(LEGNET_LATCH_OFFSET_NS) + (int32_t)LGM_TICKS(slot_delays[i]))
static const uint32_t slot_delays[LEGNET_N_REPLY_SLOTS] = LEGNET_SLOT_DELAY_NS;

/* run cycles up to (not including) cycle `until`, each sync on its deadline, nothing received */
static void run_until(int32_t until)
{
    uint8_t out[LEGNET_SYNC_CHARS];
    while (m.k < until) {
        lgm_sync_frame(&m, lgm_next_deadline(&m), out);
        lgm_close_cycle(&m);
        if (lgm_host_pending(&m) > LGM_HOST_TX_RING / 2)
            drain(); /* as the host line does */
    }
}

static void test_helpers(void)
{
    CHECK(lgm_crc16((const uint8_t *)"123456789", 9) == 0x29b1); /* CRC-16/CCITT-FALSE check value */
    const uint8_t kat[] = LEGNET_CRC12_KAT_SYMBOLS;
    CHECK(lgm_crc12(kat, sizeof kat, LEGNET_CRC12_INIT) == LEGNET_CRC12_KAT);
    /* COBS round trips, zeros anywhere, and malformed input refused */
    const uint8_t in[] = {0, 1, 0, 0, 2, 3, 0};
    uint8_t enc[16], dec[16];
    uint8_t n = lgm_cobs_encode(in, sizeof in, enc);
    CHECK(n == sizeof in + 1);
    CHECK(memchr(enc, 0, n) == 0);
    CHECK(lgm_cobs_decode(enc, n, dec) == (int16_t)sizeof in && memcmp(dec, in, sizeof in) == 0);
    const uint8_t bad1[] = {5, 1, 2};
    CHECK(lgm_cobs_decode(bad1, sizeof bad1, dec) < 0); /* a block longer than the chunk */
    const uint8_t bad2[] = {3, 0, 2};
    CHECK(lgm_cobs_decode(bad2, sizeof bad2, dec) < 0);
    /* slot windows: nominal, the window's edges and one tick beyond, the management slot, strays (SPEC 5.4) */
    uint8_t on;
    int32_t half = (int32_t)LGM_TICKS(LEGNET_HALF_WINDOW_NS);
    for (int i = 0; i <= LEGNET_N_SLAVES; i++) {
        CHECK(lgm_slot_of(SLOT_T(i), &on) == i && on);
        CHECK(lgm_slot_of(SLOT_T(i) - half, &on) == i && on);
        CHECK(lgm_slot_of(SLOT_T(i) + half, &on) == i && on);
        CHECK(lgm_slot_of(SLOT_T(i) + half + 1, &on) == i && !on);
        CHECK(lgm_slot_of(SLOT_T(i) - half - 1, &on) == i && !on);
    }
    CHECK(lgm_slot_of(0, &on) < 0);
    CHECK(lgm_slot_of(-5000, &on) < 0);
    CHECK(lgm_slot_of(SLOT_T(LEGNET_N_SLAVES) + (SLOT_T(1) - SLOT_T(0)), &on) < 0);
    /* sample decoding (SPEC 7.4) */
    struct lgm_frame f = {0, 0, 1, {LEGNET_DATA_CODEWORDS[42]}};
    uint16_t v;
    CHECK(lgm_decode_sample(&f, &v) == LEGNET_SAMPLE_OK && v == 42);
    f.data[0] = LEGNET_SAT_HIGH;
    CHECK(lgm_decode_sample(&f, &v) == LEGNET_SAMPLE_SAT_HIGH);
    f.data[0] = LEGNET_IDLE;
    CHECK(lgm_decode_sample(&f, &v) == LEGNET_SAMPLE_CORRUPT);
    f.data[0] = 0xff;
    CHECK(lgm_decode_sample(&f, &v) == LEGNET_SAMPLE_CORRUPT);
    f.data[0] = LEGNET_DATA_CODEWORDS[1];
    f.len = 2;
    CHECK(lgm_decode_sample(&f, &v) == LEGNET_SAMPLE_CORRUPT);
}

static void test_schedule(void)
{
    lgm_init(&m, 0, T_FIRST, 1);
    uint8_t first;
    CHECK(lgm_host_pop(&m, &first) && first == 0); /* a delimiter before the HELLO (SPEC 12.3) */
    drain();
    const uint8_t *h = find(LGM_T_HELLO, 0);
    CHECK(h && body_len[0] == LGM_HELLO_LEN && h[1] == LGM_HOST_VERSION && h[2] == 1 && h[3] == 1 && h[8] == 0x2c &&
          h[9] == 1 && u32(h + 12) == F_CPU && h[16] == 1);
    /* the lead-in: five syncs with SEQ 59..63, no records (SPEC 8.1) */
    uint8_t out[LEGNET_SYNC_CHARS];
    CHECK(m.k == 1 - LEGNET_LOCK_SYNCS);
    for (int i = 0; i < LEGNET_LOCK_SYNCS - 1; i++) {
        lgm_ticks_t due = lgm_next_deadline(&m);
        CHECK(lgm_sync_frame(&m, due, out) == LEGNET_SYNC_CHARS);
        CHECK(out[0] == LEGNET_PREAMBLE_BYTE && out[1] == LEGNET_SYNC && out[2] == LEGNET_DATA_CODEWORDS[59 + i] &&
              out[3] == LEGNET_IDLE);
        CHECK(!lgm_is_open(&m));
    }
    drain();
    CHECK(n_bodies == 0);
    /* the absolute grid: three periods are exactly 160000 ticks at 16 MHz (SPEC 5.1), and 300 of them one second */
    lgm_ticks_t t0 = lgm_next_deadline(&m);
    CHECK(t0 == T_FIRST + 5 * 53333u + 1); /* 5 * 53333.33 rounded down */
    run_until(3);
    CHECK(lgm_next_deadline(&m) - t0 == 160000u);
    drain();
    const uint8_t *r = find(LGM_T_CYCLE, 2);
    CHECK(r && u32(r + 1) == 2 && slot_word(r, 0) == (uint16_t)(LEGNET_SAMPLE_MISSING << 12));
    run_until(250);
    drain();
    run_until(300);
    CHECK(lgm_next_deadline(&m) - t0 == F_CPU);
    drain();
    r = find_cycle(299);
    CHECK(r && find(LGM_T_COUNTERS, 0) != 0 && bad_bodies == 0 && m.c.dropped == 0);
    /* an overrun: a sync later than the slack is skipped and recorded OVERRUN (SPEC 8.1) */
    lgm_ticks_t due = lgm_next_deadline(&m);
    CHECK(lgm_sync_frame(&m, due + LGM_TICKS(900000), out) == 0);
    CHECK(m.c.overruns == 1);
    CHECK(lgm_sync_frame(&m, lgm_next_deadline(&m) + LGM_TICKS(800000), out) == LEGNET_SYNC_CHARS); /* within slack */
    lgm_close_cycle(&m);
    drain();
    r = find(LGM_T_CYCLE, 0);
    CHECK(r && u32(r + 1) == 300 && slot_word(r, 3) == (uint16_t)(LEGNET_SAMPLE_OVERRUN << 12));
    r = find(LGM_T_CYCLE, 1);
    CHECK(r && u32(r + 1) == 301 && (r[5] | r[6] << 8) == LGM_TICKS(800000));
    /* prepared on its deadline, sent 9 ticks later (the HAL's lgm_sync_sent): lateness and windows from the send */
    due = lgm_next_deadline(&m);
    lgm_sync_frame(&m, due, out);
    lgm_sync_sent(&m, due + 9);
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[3], 0, due + 9 + SLOT_T(0) + LGM_TICKS(LEGNET_HALF_WINDOW_NS));
    lgm_close_cycle(&m);
    drain();
    r = find(LGM_T_CYCLE, 0);
    CHECK(r && u32(r + 1) == 302 && (r[5] | r[6] << 8) == 9 && slot_word(r, 0) == 3);
}

static void test_classification(void)
{
    lgm_init(&m, 0, T_FIRST, 1);
    run_until(0);
    drain();
    uint8_t out[LEGNET_SYNC_CHARS];
    lgm_ticks_t t = lgm_next_deadline(&m) + 7; /* a little late: windows count from the sync actually sent */
    lgm_sync_frame(&m, t, out);
    int32_t half = (int32_t)LGM_TICKS(LEGNET_HALF_WINDOW_NS);
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[10], 0, t + SLOT_T(0));                  /* slot 0: ok */
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[11], 0, t + SLOT_T(1) + half + 1);       /* slot 1: late */
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[12], 1, t + SLOT_T(2));                  /* slot 2: framing error */
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[13], 0, t + SLOT_T(3) - 20);             /* slot 3: two frames */
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[13], 0, t + SLOT_T(3) + 100);
    lgm_rx_char(&m, LEGNET_SAT_LOW, 0, t + SLOT_T(4) + half);                      /* slot 4: a status */
    /* slot 5: nothing (missing); a frame after the management slot: stray */
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[1], 0, t + SLOT_T(6) + 2 * (SLOT_T(1) - SLOT_T(0)));
    lgm_close_cycle(&m);
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[1], 0, t + 50000); /* after the close: stray */
    drain();
    const uint8_t *r = find(LGM_T_CYCLE, 0);
    CHECK(r && u32(r + 1) == 0 && (r[5] | r[6] << 8) == 7);
    CHECK(r && slot_word(r, 0) == 10);
    CHECK(r && slot_word(r, 1) == (uint16_t)(LEGNET_SAMPLE_LATE << 12));
    CHECK(r && slot_word(r, 2) == (uint16_t)(LEGNET_SAMPLE_CORRUPT << 12));
    CHECK(r && slot_word(r, 3) == (uint16_t)(LEGNET_SAMPLE_CORRUPT << 12));
    CHECK(r && slot_word(r, 4) == (uint16_t)(LEGNET_SAMPLE_SAT_LOW << 12));
    CHECK(r && slot_word(r, 5) == (uint16_t)(LEGNET_SAMPLE_MISSING << 12));
    CHECK(m.c.stray == 2);
    /* two characters back to back are one frame of two: CORRUPT with one-symbol replies (SPEC 7.4) */
    t = lgm_next_deadline(&m);
    lgm_sync_frame(&m, t, out);
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[5], 0, t + SLOT_T(0));
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[5], 0, t + SLOT_T(0) + LGM_TICKS(LEGNET_CHAR_NS));
    lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[6], 0, t + SLOT_T(2));
    lgm_close_cycle(&m);
    drain();
    r = find(LGM_T_CYCLE, 0);
    CHECK(r && slot_word(r, 0) == (uint16_t)(LEGNET_SAMPLE_CORRUPT << 12) && slot_word(r, 2) == 6);
}

/* one management transaction against a slave that answers `resp` (7 symbols) from the cycle after the request's last
 * symbol; answer < 0: the slave stays silent. Returns the MGMT symbols the master sent, in order, in `sent`. */
static int run_mgmt(const uint8_t *resp, int answer, int cycles, uint8_t *sent)
{
    uint8_t out[LEGNET_SYNC_CHARS];
    int n_sent = 0, resp_at = -1, last_data = -1;
    for (int c = 0; c < cycles; c++) {
        lgm_ticks_t t = lgm_next_deadline(&m);
        int32_t k = m.k;
        lgm_sync_frame(&m, t, out);
        uint8_t s = LEGNET_READ_BYTE(&LEGNET_DECODE[out[3]]);
        sent[c] = s;
        if (s < 64) {
            n_sent++;
            last_data = k;
        } else if (last_data >= 0 && resp_at < 0 && k == last_data + 1)
            resp_at = k;
        if (answer >= 0 && resp_at >= 0 && k - resp_at < LEGNET_RESPONSE_LENGTH)
            lgm_rx_char(&m, LEGNET_DATA_CODEWORDS[resp[k - resp_at]], 0, t + SLOT_T(LEGNET_N_SLAVES));
        if (resp_at >= 0 && k - resp_at == LEGNET_RESPONSE_LENGTH - 1)
            resp_at = -1, last_data = -1;
        lgm_close_cycle(&m);
    }
    return n_sent;
}

static void test_mgmt(void)
{
    lgm_init(&m, 0, T_FIRST, 1);
    run_until(0);
    drain();
    uint8_t sent[200];
    /* a READ of slave 2's register 0: request HDR REG CRC CRC after an IDLE, the response parsed (SPEC 6.3-6.5) */
    const uint8_t req[] = {LGM_T_READ, 0x55, 2, 0};
    host_send(req, sizeof req);
    uint8_t resp[7] = {2 << 2, 0, 0, 4, 1, 0, 0}; /* address 2, status OK */
    uint16_t crc = lgm_crc12(resp, 5, 0);
    resp[5] = (uint8_t)(crc >> 6), resp[6] = (uint8_t)(crc & 63);
    CHECK(run_mgmt(resp, 1, 20, sent) == 4);
    uint8_t hdr[2] = {2 << 2, 0};
    uint16_t rc = lgm_crc12(hdr, 2, 0);
    CHECK(sent[0] == LEGNET_SYM_IDLE && sent[1] == 8 && sent[2] == 0 && sent[3] == (rc >> 6) && sent[4] == (rc & 63));
    drain();
    const uint8_t *r = find(LGM_T_MGMT, 0);
    CHECK(r && r[1] == 0x55 && r[2] == LGM_RESULT_OK && r[3] == 2 && r[5] == 0 && r[6] == 0 && (r[7] | r[8] << 8) == 0x0101 &&
          r[9] == 1);
    /* a silent slave: three attempts (two retries, SPEC 6.9), each after the failed one's response window, then FAILED */
    const uint8_t req2[] = {LGM_T_WRITE, 7, 3, 0x10, 0x34, 0x12};
    host_send(req2, sizeof req2);
    CHECK(run_mgmt(resp, -1, 60, sent) == 3 * 7);
    drain();
    r = find(LGM_T_MGMT, 0);
    CHECK(r && r[1] == 7 && r[2] == LGM_RESULT_FAILED && r[9] == 3);
    /* a response with another network's CRC fails as a silent one does (SPEC 6.5, 9.4) */
    const uint8_t req3[] = {LGM_T_READ, 9, 2, 0};
    host_send(req3, sizeof req3);
    uint8_t foreign[7] = {2 << 2, 0, 0, 4, 1, 0, 0};
    crc = lgm_crc12(foreign, 5, 77);
    foreign[5] = (uint8_t)(crc >> 6), foreign[6] = (uint8_t)(crc & 63);
    run_mgmt(foreign, 1, 60, sent);
    drain();
    r = find(LGM_T_MGMT, 0);
    CHECK(r && r[1] == 9 && r[2] == LGM_RESULT_FAILED);
    /* a broadcast WRITE is sent once and reported sent; a broadcast READ and a register above 63 are refused */
    const uint8_t bw[] = {LGM_T_WRITE, 1, 15, 2, 1, 0}, br[] = {LGM_T_READ, 2, 15, 0}, bigreg[] = {LGM_T_READ, 3, 1, 64};
    host_send(bw, sizeof bw);
    host_send(br, sizeof br);
    host_send(bigreg, sizeof bigreg);
    CHECK(run_mgmt(resp, -1, 12, sent) == 7);
    drain();
    CHECK(find(LGM_T_MGMT, 0) && find(LGM_T_MGMT, 0)[1] == 2 && find(LGM_T_MGMT, 0)[2] == LGM_RESULT_INVALID);
    CHECK(find(LGM_T_MGMT, 1) && find(LGM_T_MGMT, 1)[1] == 3 && find(LGM_T_MGMT, 1)[2] == LGM_RESULT_INVALID);
    CHECK(find(LGM_T_MGMT, 2) && find(LGM_T_MGMT, 2)[1] == 1 && find(LGM_T_MGMT, 2)[2] == LGM_RESULT_BROADCAST);
    /* a full queue refuses the fifth waiting request */
    for (uint8_t i = 0; i < LGM_MGMT_QUEUE + 1; i++) {
        const uint8_t q[] = {LGM_T_READ, (uint8_t)(20 + i), 1, 0};
        host_send(q, sizeof q);
    }
    drain();
    r = find(LGM_T_MGMT, 0);
    CHECK(r && r[1] == 24 && r[2] == LGM_RESULT_QUEUE_FULL);
}

static void test_host_line(void)
{
    lgm_init(&m, 5, T_FIRST, 8);
    drain();
    CHECK(find(LGM_T_HELLO, 0) && find(LGM_T_HELLO, 0)[10] == 5 && find(LGM_T_HELLO, 0)[16] == 8);
    /* garbage, a truncated frame, a bad CRC, a wrong length, an unknown type: each one bad frame, nothing answered */
    const uint8_t garbage[] = {1, 2, 3, 0, 0xff, 0xfe, 0};
    for (unsigned i = 0; i < sizeof garbage; i++)
        lgm_host_rx(&m, garbage[i]);
    uint8_t b[8] = {LGM_T_HELLO_REQ, 0, 0}, enc[16];
    uint16_t crc = lgm_crc16(b, 1);
    b[1] = (uint8_t)crc, b[2] = (uint8_t)(crc >> 8) ^ 1;
    uint8_t n = lgm_cobs_encode(b, 3, enc);
    for (uint8_t i = 0; i < n; i++)
        lgm_host_rx(&m, enc[i]);
    lgm_host_rx(&m, 0);
    const uint8_t wrong_len[] = {LGM_T_HELLO_REQ, 1}, unknown[] = {0x11};
    host_send(wrong_len, sizeof wrong_len);
    host_send(unknown, sizeof unknown);
    for (int i = 0; i < 200; i++) /* longer than any frame */
        lgm_host_rx(&m, 0x41);
    lgm_host_rx(&m, 0);
    drain();
    CHECK(n_bodies == 0);
    CHECK(m.c.host_bad == 6);
    /* and the line still works */
    const uint8_t hello[] = {LGM_T_HELLO_REQ}, cnt[] = {LGM_T_COUNTERS_REQ};
    host_send(hello, 1);
    host_send(cnt, 1);
    drain();
    CHECK(n_bodies == 2 && find(LGM_T_HELLO, 0) && find(LGM_T_COUNTERS, 0) && u32(find(LGM_T_COUNTERS, 0) + 17) == 6);
    /* a full transmit ring drops whole frames, counted; what is in it stays intact */
    for (int i = 0; i < 200; i++)
        host_send(hello, 1);
    CHECK(m.c.dropped > 0);
    drain();
    CHECK(bad_bodies == 0 && n_bodies + m.c.dropped == 200);
}

int main(void)
{
    test_helpers();
    test_schedule();
    test_classification();
    test_mgmt();
    test_host_line();
    printf("DONE %u %u\n", passed, failed);
    return failed != 0;
}
