/* master_core.c: the LegNet master's protocol logic (see master_core.h). Mirrors legnet/master.py clause by clause. */
#include "master_core.h"
#include "seq_whitening.h"

static const uint32_t slot_delay_ns[LEGNET_N_REPLY_SLOTS] = LEGNET_SLOT_DELAY_NS; /* from the sampling instant */

#define HALF_TICKS ((int32_t)LGM_TICKS(LEGNET_HALF_WINDOW_NS))
/* the cycle's slack (SPEC 5.8, 8.1): period minus the end of the management slot's guard */
#define USED_NS (LEGNET_LATCH_OFFSET_NS + LEGNET_MGMT_SLOT_DELAY_NS + LEGNET_CHAR_NS + LEGNET_GUARD_NS)
#define SLACK_TICKS ((int32_t)(LGM_PERIOD_NUM / LGM_PERIOD_DEN) - (int32_t)LGM_TICKS(USED_NS))

/* ---- pure helpers ---- */

uint16_t lgm_crc16(const uint8_t *p, uint8_t n) /* CRC-16/CCITT-FALSE (SPEC 11.2, 12.3) */
{
    uint16_t crc = LEGNET_CRC16_INIT;
    for (uint8_t i = 0; i < n; i++) {
        crc ^= (uint16_t)p[i] << 8;
        for (uint8_t b = 0; b < 8; b++)
            crc = crc & 0x8000 ? (uint16_t)(crc << 1) ^ LEGNET_CRC16_POLY : (uint16_t)(crc << 1);
    }
    return crc;
}

uint16_t lgm_crc12(const uint8_t *symbols, uint8_t n, uint16_t init) /* SPEC 6.5, as slave_core.c */
{
    uint16_t crc = init & 0xfff;
    for (uint8_t i = 0; i < n; i++)
        crc = ((crc << 6) & 0xfff) ^ LEGNET_READ_WORD(&LEGNET_CRC12_TABLE[((crc >> 6) ^ symbols[i]) & 63]);
    return crc;
}

uint8_t lgm_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t code_at = 0, o = 1, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xff) { /* never with a body of at most 64 bytes, kept for the general case */
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int16_t lgm_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || i + code - 1 > n)
            return -1;
        for (uint8_t j = 1; j < code; j++) {
            if (in[i] == 0)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xff && i < n)
            out[o++] = 0;
    }
    return o;
}

/* the slot table in ticks, from the sync's first bit (computed once: 64-bit arithmetic is slow on an AVR) */
static int32_t slot_lo[LEGNET_N_REPLY_SLOTS + 1]; /* slot i takes offsets in [slot_lo[i], slot_lo[i + 1]) */
static int32_t slot_start[LEGNET_N_REPLY_SLOTS];
static uint8_t slots_ready;

static void init_slots(void)
{
    /* legnet/master.py _assemble: the nearest slot by the slot spacing, floor((off - slot0 + step / 2) / step) */
    const int32_t slot0 = (int32_t)LGM_TICKS(LEGNET_LATCH_OFFSET_NS + slot_delay_ns[0]);
    const int32_t step = (int32_t)LGM_TICKS(slot_delay_ns[1] - slot_delay_ns[0]);
    for (uint8_t i = 0; i <= LEGNET_N_REPLY_SLOTS; i++)
        slot_lo[i] = slot0 - step / 2 + (int32_t)i * step;
    for (uint8_t i = 0; i < LEGNET_N_REPLY_SLOTS; i++)
        slot_start[i] = (int32_t)LGM_TICKS(LEGNET_LATCH_OFFSET_NS + slot_delay_ns[i]);
    slots_ready = 1;
}

int8_t lgm_slot_of(int32_t offset, uint8_t *on_time)
{
    if (!slots_ready)
        init_slots();
    *on_time = 0;
    if (offset < slot_lo[0] || offset >= slot_lo[LEGNET_N_REPLY_SLOTS])
        return -1; /* before slot 0 or after the management slot: stray */
    uint8_t slot = 0;
    while (offset >= slot_lo[slot + 1])
        slot++;
    *on_time = offset >= slot_start[slot] - HALF_TICKS && offset <= slot_start[slot] + HALF_TICKS;
    return (int8_t)slot;
}

uint8_t lgm_decode_sample(const struct lgm_frame *f, uint16_t *value)
{
    /* SPEC 7.1-7.4, protocol/frames.py decode_sample */
    *value = 0;
    if (f->len != LEGNET_REPLY_SYMBOLS)
        return LEGNET_SAMPLE_CORRUPT;
    uint8_t first = LEGNET_READ_BYTE(&LEGNET_DECODE[f->data[0]]);
    if (first == LEGNET_DECODE_INVALID)
        return LEGNET_SAMPLE_CORRUPT;
    if (first >= LEGNET_DECODE_CONTROL) {
        uint8_t st;
        switch (first) {
        case LEGNET_SYM_SAT_LOW: st = LEGNET_SAMPLE_SAT_LOW; break;
        case LEGNET_SYM_SAT_HIGH: st = LEGNET_SAMPLE_SAT_HIGH; break;
        case LEGNET_SYM_ADC_FAULT: st = LEGNET_SAMPLE_ADC_FAULT; break;
        case LEGNET_SYM_NOT_CALIBRATED: st = LEGNET_SAMPLE_NOT_CALIBRATED; break;
        default: return LEGNET_SAMPLE_CORRUPT; /* SYNC or IDLE is no status */
        }
        for (uint8_t i = 1; i < LEGNET_REPLY_SYMBOLS; i++)
            if (LEGNET_READ_BYTE(&LEGNET_DECODE[f->data[i]]) != LEGNET_SYM_IDLE)
                return LEGNET_SAMPLE_CORRUPT;
        return st;
    }
    uint16_t v = first;
    for (uint8_t i = 1; i < LEGNET_REPLY_SYMBOLS; i++) {
        uint8_t s = LEGNET_READ_BYTE(&LEGNET_DECODE[f->data[i]]);
        if (s >= LEGNET_DECODE_CONTROL)
            return LEGNET_SAMPLE_CORRUPT;
        v = (uint16_t)(v << 6 | s);
    }
    if (v > LEGNET_SAMPLE_MAX)
        return LEGNET_SAMPLE_CORRUPT;
    *value = v;
    return LEGNET_SAMPLE_OK;
}

/* ---- the host line (SPEC 12.3) ---- */

uint16_t lgm_host_pending(const struct lgm_master *m)
{
    return (uint16_t)((m->tx_head - m->tx_tail) & (LGM_HOST_TX_RING - 1));
}

uint8_t lgm_host_pop(struct lgm_master *m, uint8_t *byte)
{
    uint16_t t = m->tx_tail;
    if (t == m->tx_head)
        return 0;
    *byte = m->tx[t];
    m->tx_tail = (uint16_t)((t + 1) & (LGM_HOST_TX_RING - 1));
    return 1;
}

/* one frame to the host, whole or not at all (counted in DROPPED) */
static void host_send(struct lgm_master *m, uint8_t *body, uint8_t n)
{
    uint16_t crc = lgm_crc16(body, n);
    body[n] = (uint8_t)crc;
    body[n + 1] = (uint8_t)(crc >> 8);
    uint8_t enc[LGM_MAX_CHUNK + 1];
    uint8_t len = lgm_cobs_encode(body, (uint8_t)(n + 2), enc);
    enc[len++] = 0;
    if ((uint16_t)(LGM_HOST_TX_RING - 1 - lgm_host_pending(m)) < len) {
        m->c.dropped++;
        return;
    }
    uint16_t h = m->tx_head;
    for (uint8_t i = 0; i < len; i++) {
        m->tx[h] = enc[i];
        h = (uint16_t)((h + 1) & (LGM_HOST_TX_RING - 1));
    }
    m->tx_head = h; /* published last: lgm_host_pop never sees half a frame */
}

static uint8_t put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return 2;
}

static uint8_t put32(uint8_t *p, uint32_t v)
{
    put16(p, (uint16_t)v);
    put16(p + 2, (uint16_t)(v >> 16));
    return 4;
}

static void send_hello(struct lgm_master *m)
{
    uint8_t b[LGM_HELLO_LEN + 2], i = 0;
    b[i++] = LGM_T_HELLO;
    b[i++] = LGM_HOST_VERSION;
    i += put16(b + i, LEGNET_PROTOCOL_VERSION);
    i += put16(b + i, LGM_FIRMWARE_ID);
    b[i++] = LEGNET_N_SLAVES;
    b[i++] = LEGNET_SAMPLE_BITS;
    i += put16(b + i, LGM_CYCLE_HZ);
    i += put16(b + i, m->network_id);
    i += put32(b + i, F_CPU);
    b[i++] = m->reset_cause;
    host_send(m, b, i);
}

static void send_counters(struct lgm_master *m)
{
    uint8_t b[LGM_COUNTERS_LEN + 2], i = 0;
    b[i++] = LGM_T_COUNTERS;
    i += put32(b + i, (uint32_t)(m->open_k));
    i += put32(b + i, m->c.overruns);
    i += put32(b + i, m->c.stray);
    i += put32(b + i, m->c.dropped);
    i += put32(b + i, m->c.host_bad);
    i += put32(b + i, m->c.host_overflow);
    i += put32(b + i, m->c.radio_overflow);
    host_send(m, b, i);
}

static void send_result(struct lgm_master *m, const struct lgm_request *r, uint8_t result, uint8_t status, uint16_t value,
                        uint8_t attempts)
{
    uint8_t b[LGM_MGMT_LEN + 2], i = 0;
    b[i++] = LGM_T_MGMT;
    b[i++] = r->tag;
    b[i++] = result;
    b[i++] = r->addr;
    b[i++] = r->op;
    b[i++] = r->reg;
    b[i++] = status;
    i += put16(b + i, value);
    b[i++] = attempts;
    host_send(m, b, i);
}

static void send_record(struct lgm_master *m, int32_t k, uint16_t lateness, const uint8_t *status, const uint16_t *value)
{
    uint8_t b[LGM_CYCLE_LEN + 2], i = 0;
    b[i++] = LGM_T_CYCLE;
    i += put32(b + i, (uint32_t)k);
    i += put16(b + i, lateness);
    for (uint8_t s = 0; s < LEGNET_N_SLAVES; s++)
        i += put16(b + i, (uint16_t)((uint16_t)status[s] << 12 | (value[s] & 0xfff)));
    host_send(m, b, i);
    m->cycles++;
    if (++m->since_counters == LGM_CYCLE_HZ) { /* once a second (SPEC 12.4) */
        m->since_counters = 0;
        send_counters(m);
    }
}

/* ---- management (SPEC 6.3-6.9, legnet/master.py) ---- */

static void queue_request(struct lgm_master *m, const struct lgm_request *r)
{
    if (r->addr > LEGNET_BROADCAST || r->reg > 63 || (r->op == LEGNET_OP_READ && r->addr == LEGNET_BROADCAST)) {
        send_result(m, r, LGM_RESULT_INVALID, 0, 0, 0);
        return;
    }
    if (m->q_len >= LGM_MGMT_QUEUE) {
        send_result(m, r, LGM_RESULT_QUEUE_FULL, 0, 0, 0);
        return;
    }
    m->queue[(m->q_head + m->q_len) % LGM_MGMT_SLOTS] = *r;
    m->queue[(m->q_head + m->q_len) % LGM_MGMT_SLOTS].attempts = 0;
    m->q_len++;
}

static void start_transaction(struct lgm_master *m)
{
    const struct lgm_request *r = &m->cur;
    uint8_t *s = m->symbols, n = 0;
    s[n++] = (uint8_t)(r->addr << 2 | r->op);
    s[n++] = r->reg;
    if (r->op == LEGNET_OP_WRITE) {
        s[n++] = (uint8_t)((r->value >> 12) & 63);
        s[n++] = (uint8_t)((r->value >> 6) & 63);
        s[n++] = (uint8_t)(r->value & 63);
    }
    uint16_t crc = lgm_crc12(s, n, m->network_id);
    s[n++] = (uint8_t)(crc >> 6);
    s[n++] = (uint8_t)(crc & 63);
    m->n_symbols = n;
    m->sent = 0;
    m->cur.attempts++;
}

/* this cycle's MGMT symbol 0..63, or -1 for IDLE (master.py _next_mgmt_symbol) */
static int8_t next_mgmt_symbol(struct lgm_master *m, int32_t k)
{
    if (!m->busy) {
        if (k <= m->hold_until || !m->q_len || !m->idle_before_next) {
            m->idle_before_next = 1;
            return -1;
        }
        m->cur = m->queue[m->q_head];
        m->q_head = (uint8_t)((m->q_head + 1) % LGM_MGMT_SLOTS);
        m->q_len--;
        m->busy = 1;
        start_transaction(m);
    }
    if (m->sent < m->n_symbols) {
        uint8_t sym = m->symbols[m->sent++];
        if (m->sent == m->n_symbols) {
            m->last_cycle = k;
            m->n_reply = 0;
        }
        m->idle_before_next = 0;
        return (int8_t)sym;
    }
    m->idle_before_next = 1;
    return -1; /* IDLE while the response comes in */
}

static void finish(struct lgm_master *m, uint8_t result, uint8_t status, uint16_t value)
{
    m->busy = 0;
    send_result(m, &m->cur, result, status, value, m->cur.attempts);
}

static void retry(struct lgm_master *m)
{
    /* the slave may still be sending the old response: IDLE until its window has passed (SPEC 6.4) */
    m->hold_until = m->last_cycle + LEGNET_RESPONSE_LENGTH;
    if (m->cur.attempts > LGM_RETRIES) {
        finish(m, LGM_RESULT_FAILED, 0, 0);
        return;
    }
    /* the same request again, first in the queue (master.py appendleft; a slot is kept for it) */
    m->busy = 0;
    m->q_head = (uint8_t)((m->q_head + LGM_MGMT_SLOTS - 1) % LGM_MGMT_SLOTS);
    m->queue[m->q_head] = m->cur;
    m->q_len++;
}

static void on_mgmt_reply(struct lgm_master *m, int32_t k, const struct lgm_frame *f)
{
    if (!m->busy || m->sent < m->n_symbols || k <= m->last_cycle)
        return;
    if (m->cur.addr == LEGNET_BROADCAST) {
        finish(m, LGM_RESULT_BROADCAST, 0, 0);
        return;
    }
    uint8_t sym = LEGNET_DECODE_INVALID;
    if (f != 0 && f->len == 1)
        sym = LEGNET_READ_BYTE(&LEGNET_DECODE[f->data[0]]);
    if (sym >= LEGNET_DECODE_CONTROL) { /* nothing, IDLE, a control symbol or no codeword */
        retry(m);
        return;
    }
    m->reply[m->n_reply++] = sym;
    if (m->n_reply < LEGNET_RESPONSE_LENGTH)
        return;
    const uint8_t *r = m->reply;
    uint16_t crc = lgm_crc12(r, 5, m->network_id);
    if (crc != (uint16_t)(r[5] << 6 | r[6]) || r[2] > 15 || (r[0] >> 2) != m->cur.addr || r[1] != m->cur.reg) {
        retry(m); /* a foreign slave's CRC, a wider value, another address or register (SPEC 6.5, 6.9) */
        return;
    }
    finish(m, LGM_RESULT_OK, r[0] & 3, (uint16_t)((uint16_t)r[2] << 12 | (uint16_t)r[3] << 6 | r[4]));
}

/* ---- the cycle (SPEC 5, 8) ---- */

void lgm_init(struct lgm_master *m, uint16_t network_id, lgm_ticks_t t_first, uint8_t reset_cause)
{
    uint8_t *raw = (uint8_t *)m;
    for (uint16_t i = 0; i < sizeof *m; i++)
        raw[i] = 0;
    m->network_id = network_id & 0xfff;
    legnet_seq_whitening(m->network_id, m->whiten);
    m->reset_cause = reset_cause;
    m->k = 1 - LEGNET_LOCK_SYNCS; /* the lead-in (SPEC 8.1) */
    m->deadline = t_first;
    m->hold_until = -1;
    m->last_cycle = -1;
    m->tx[m->tx_head++] = 0; /* ends whatever frame a reset cut short on the line (SPEC 12.3) */
    if (!slots_ready)
        init_slots();
    send_hello(m);
}

static void advance(struct lgm_master *m)
{
    m->k++;
    m->frac += (uint32_t)(LGM_PERIOD_NUM % LGM_PERIOD_DEN);
    uint32_t whole = (uint32_t)(LGM_PERIOD_NUM / LGM_PERIOD_DEN);
    if (m->frac >= LGM_PERIOD_DEN) {
        m->frac -= (uint32_t)LGM_PERIOD_DEN;
        whole++;
    }
    m->deadline += whole;
}

uint8_t lgm_sync_frame(struct lgm_master *m, lgm_ticks_t now, uint8_t out[LEGNET_SYNC_CHARS])
{
    if (m->open)
        lgm_close_cycle(m);
    int32_t k = m->k;
    int32_t late = (int32_t)(now - m->deadline);
    if (late < 0)
        late = 0;
    uint16_t lateness = late > 0xffff ? 0xffff : (uint16_t)late;
    int8_t mgmt = -1;
    if (k >= 0) {
        if (late > SLACK_TICKS) {
            /* too late for this cycle's replies to end before the next sync: skipped, counted (SPEC 8.1) */
            uint8_t st[LEGNET_N_SLAVES];
            uint16_t v[LEGNET_N_SLAVES];
            for (uint8_t i = 0; i < LEGNET_N_SLAVES; i++) {
                st[i] = LEGNET_SAMPLE_OVERRUN;
                v[i] = 0;
            }
            m->c.overruns++;
            m->open_k = k;
            send_record(m, k, lateness, st, v);
            advance(m);
            return 0;
        }
        mgmt = next_mgmt_symbol(m, k);
        m->open = 1;
        m->open_k = k;
        m->t_sync = now;
        m->open_deadline = m->deadline;
        m->lateness = lateness;
        m->n_frames = 0;
    }
    uint8_t n = 0;
    for (uint8_t i = 0; i < LEGNET_PREAMBLE_CHARS; i++)
        out[n++] = LEGNET_PREAMBLE_BYTE;
    out[n++] = LEGNET_SYNC;
    out[n++] = LEGNET_READ_BYTE(&LEGNET_DATA_CODEWORDS[m->whiten[(uint32_t)(k + 64 * LEGNET_LOCK_SYNCS) % LEGNET_SEQ_MODULUS]]);
    out[n++] = mgmt < 0 ? LEGNET_IDLE : LEGNET_READ_BYTE(&LEGNET_DATA_CODEWORDS[(uint8_t)mgmt]);
    advance(m);
    return n;
}

void lgm_sync_sent(struct lgm_master *m, lgm_ticks_t t_sent)
{
    if (!m->open)
        return;
    int32_t late = (int32_t)(t_sent - m->open_deadline);
    m->t_sync = t_sent;
    m->lateness = late <= 0 ? 0 : late > 0xffff ? 0xffff : (uint16_t)late;
}

void lgm_rx_char(struct lgm_master *m, uint8_t byte, uint8_t framing_error, lgm_ticks_t t_first)
{
    if (!m->open || (int32_t)(t_first - m->t_sync) < 0) {
        m->c.stray++; /* outside every cycle: between a cycle's close and the next sync, or the lead-in */
        return;
    }
    if (framing_error)
        byte = 0x00; /* as the radio model delivers it: no codeword (SPEC 3.4, 10) */
    struct lgm_frame *f = m->n_frames ? &m->frames[m->n_frames - 1] : 0;
    if (f != 0 && (int32_t)(t_first - f->end) <= (int32_t)LGM_FRAME_GAP_TICKS) {
        if (f->len < LEGNET_REPLY_SYMBOLS)
            f->data[f->len] = byte;
        if (f->len < 255)
            f->len++;
        f->end = t_first + LGM_TICKS(LEGNET_CHAR_NS);
        return;
    }
    if (m->n_frames >= LGM_MAX_FRAMES) {
        m->c.radio_overflow++;
        return;
    }
    f = &m->frames[m->n_frames++];
    f->first = t_first;
    f->end = t_first + LGM_TICKS(LEGNET_CHAR_NS);
    f->len = 1;
    f->data[0] = byte;
}

void lgm_close_cycle(struct lgm_master *m)
{
    if (!m->open)
        return;
    m->open = 0;
    uint8_t status[LEGNET_N_SLAVES];
    uint16_t value[LEGNET_N_SLAVES];
    for (uint8_t i = 0; i < LEGNET_N_SLAVES; i++) {
        status[i] = LEGNET_SAMPLE_MISSING;
        value[i] = 0;
    }
    const struct lgm_frame *mgmt = 0;
    for (uint8_t i = 0; i < m->n_frames; i++) {
        const struct lgm_frame *f = &m->frames[i];
        uint8_t on_time;
        int8_t slot = lgm_slot_of((int32_t)(f->first - m->t_sync), &on_time);
        if (slot < 0) {
            m->c.stray++;
            continue;
        }
        if (slot == LEGNET_N_SLAVES) {
            if (on_time)
                mgmt = f;
            continue;
        }
        if (status[slot] != LEGNET_SAMPLE_MISSING) {
            status[slot] = LEGNET_SAMPLE_CORRUPT; /* two replies in one slot: a babbler (SPEC 7.4) */
            value[slot] = 0;
            continue;
        }
        uint16_t v;
        uint8_t st = lgm_decode_sample(f, &v);
        if (st == LEGNET_SAMPLE_CORRUPT)
            status[slot] = st;
        else if (!on_time)
            status[slot] = LEGNET_SAMPLE_LATE; /* SPEC 5.4 */
        else {
            status[slot] = st;
            value[slot] = v;
        }
    }
    on_mgmt_reply(m, m->open_k, mgmt);
    send_record(m, m->open_k, m->lateness, status, value);
}

/* ---- host requests (SPEC 12.5) ---- */

static void host_frame(struct lgm_master *m, const uint8_t *b, uint8_t n)
{
    if (n < 3 || lgm_crc16(b, (uint8_t)(n - 2)) != (uint16_t)(b[n - 2] | b[n - 1] << 8)) {
        m->c.host_bad++;
        return;
    }
    n = (uint8_t)(n - 2);
    struct lgm_request r = {0, 0, 0, 0, 0, 0};
    switch (b[0]) {
    case LGM_T_HELLO_REQ:
        if (n != 1)
            break;
        send_hello(m);
        return;
    case LGM_T_COUNTERS_REQ:
        if (n != 1)
            break;
        send_counters(m);
        return;
    case LGM_T_READ:
        if (n != 4)
            break;
        r.tag = b[1], r.addr = b[2], r.reg = b[3], r.op = LEGNET_OP_READ;
        queue_request(m, &r);
        return;
    case LGM_T_WRITE:
        if (n != 6)
            break;
        r.tag = b[1], r.addr = b[2], r.reg = b[3], r.op = LEGNET_OP_WRITE;
        r.value = (uint16_t)(b[4] | b[5] << 8);
        queue_request(m, &r);
        return;
    default: break;
    }
    m->c.host_bad++; /* an unknown type or a wrong length (SPEC 12.3) */
}

void lgm_host_rx(struct lgm_master *m, uint8_t byte)
{
    if (byte != 0) {
        if (m->rx_len < sizeof m->rx)
            m->rx[m->rx_len++] = byte;
        else
            m->rx_bad = 1; /* too long for any frame */
        return;
    }
    if (m->rx_len == 0 && !m->rx_bad)
        return; /* an empty chunk: two delimiters in a row */
    uint8_t dec[sizeof m->rx];
    int16_t n = m->rx_bad ? -1 : lgm_cobs_decode(m->rx, m->rx_len, dec);
    m->rx_len = 0;
    m->rx_bad = 0;
    if (n < 0) {
        m->c.host_bad++;
        return;
    }
    host_frame(m, dec, (uint8_t)n);
}
