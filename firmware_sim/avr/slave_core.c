/* slave_core.c: the LegNet slave's protocol logic (see slave_core.h). Mirrors firmware_sim/slave.py clause by clause. */
#include "slave_core.h"

enum { RX_HUNT = 0, RX_SEQ = 1, RX_MGMT = 2 };

#define GAP_TICKS LG_TICKS(LEGNET_SYNC_GAP_NS) /* SPEC 5.7 */
#define DRIFT_CLAMP_Q16 655                    /* correct at most 1 % of oscillator error (SPEC 5.5 tolerates 0.54 %) */

static const uint32_t slot_delay_ns[LEGNET_N_REPLY_SLOTS] = LEGNET_SLOT_DELAY_NS;

uint8_t lg_decode(uint8_t byte) { return LEGNET_READ_BYTE(&LEGNET_DECODE[byte]); }

uint8_t lg_encode(uint8_t value) { return LEGNET_READ_BYTE(&LEGNET_DATA_CODEWORDS[value & 63]); }

uint16_t lg_crc12(const uint8_t *symbols, uint8_t n, uint16_t init)
{
    uint16_t crc = init & 0xfff; /* the network id (SPEC 6.5) */
#ifdef LG_FAULT_MGMT_CRC
    crc = 0; /* planted: the CRC of network 0 whatever the id */
#endif
    for (uint8_t i = 0; i < n; i++)
        crc = ((crc << 6) & 0xfff) ^ LEGNET_READ_WORD(&LEGNET_CRC12_TABLE[((crc >> 6) ^ symbols[i]) & 63]);
    return crc;
}

uint8_t lg_convert(uint16_t raw, uint16_t gain_q12, uint16_t offset_q4, uint8_t *value)
{
    /* the converter itself clipped: the input is outside its range whatever the registers say (SPEC 7.2) */
    if (raw == 0)
        return LEGNET_SAMPLE_SAT_LOW;
    if (raw >= LG_ADC_MAX_CODE)
        return LEGNET_SAMPLE_SAT_HIGH;
    /* x: the reading in 1/16 counts at gain 1.0 (board.h: 8 codes per count) */
    int32_t x_q4 = ((int32_t)raw - LG_BOARD_ADC_ZERO_CODE) * (16 / LG_BOARD_ADC_CODES_PER_COUNT);
    int32_t offset = (int16_t)offset_q4;
    /* counts = floor(gain/4096 * x/16 + offset/16 + 1/2), exact in integers (firmware_sim/adc.py's map) */
    int32_t counts = ((int32_t)gain_q12 * x_q4 + (offset + 8) * 4096L) >> 16;
    if (counts < 0)
        return LEGNET_SAMPLE_SAT_LOW;
    if (counts > (int32_t)LEGNET_SAMPLE_MAX)
        return LEGNET_SAMPLE_SAT_HIGH;
    *value = (uint8_t)counts;
    return LEGNET_SAMPLE_OK;
}

void lg_init(struct lg_slave *s, const struct lg_persist *p)
{
    uint8_t *raw = (uint8_t *)s;
    for (uint16_t i = 0; i < sizeof *s; i++)
        raw[i] = 0;
    s->address = p->address;
    s->network_id = p->network_id & 0xfff;
    s->resets = p->resets;
    uint8_t w[LEGNET_SEQ_MODULUS];
    legnet_seq_whitening(s->network_id, w);
    for (uint8_t i = 0; i < LEGNET_SEQ_MODULUS; i++)
        s->dewhiten[w[i]] = i;
    s->mode = LEGNET_MODE_RUN; /* power-up state (SPEC 6.8) */
    s->slot = p->address;
    s->gain = 4096;
    s->offset = p->factory_offset;
    s->calibrated = p->calibrated ? 1 : 0;
    for (uint8_t i = 0; i < LEGNET_N_CAL_REGISTERS; i++)
        s->cal[i] = p->cal[i];
    s->need_idle = 1; /* the assembler waits for an IDLE (SPEC 6.3, 6.8) */
    s->rx_state = RX_HUNT;
    s->period_q4 = LG_PERIOD_TICKS * 16UL;
    for (uint8_t i = 0; i < LEGNET_N_REPLY_SLOTS; i++)
        s->slot_ticks[i] = LG_TICKS32(slot_delay_ns[i]);
}

/* ---- management (SPEC 6) ---- */

uint8_t lg_read_register(struct lg_slave *s, uint8_t reg, uint16_t *value)
{
    if (reg >= 32 || !((LEGNET_REG_VALID_MASK >> reg) & 1)) {
        *value = 0;
        return LEGNET_STATUS_BAD_REGISTER;
    }
    uint16_t v;
    switch (reg) {
    case LEGNET_REG_PROTOCOL_VERSION: v = LEGNET_PROTOCOL_VERSION; break;
    case LEGNET_REG_FIRMWARE_ID: v = LG_FIRMWARE_ID; break;
    case LEGNET_REG_MODE: v = s->mode; break;
    case LEGNET_REG_SLOT: v = s->slot; break;
    case LEGNET_REG_ADC_GAIN: v = s->gain; break;
    case LEGNET_REG_ADC_OFFSET: v = s->offset; break;
    case LEGNET_REG_STATUS: v = (uint16_t)(s->calibrated | (s->adc_fault << 1) | (s->saturated << 2)); break;
    case LEGNET_REG_CALIBRATED: v = s->calibrated; break;
    case LEGNET_REG_SYNCS_MISSED: v = s->syncs_missed; break;
    case LEGNET_REG_RX_ERRORS: v = s->rx_errors; break;
    case LEGNET_REG_MGMT_ERRORS: v = s->mgmt_errors; break;
    case LEGNET_REG_FOREIGN_SYNCS: v = s->foreign_syncs; break;
    case LEGNET_REG_NETWORK_ID: v = s->network_id; break;
    case LEGNET_REG_RESETS: v = s->resets; break;
    default: v = s->cal[reg - LEGNET_REG_CAL_0]; break;
    }
    *value = v;
    return LEGNET_STATUS_OK;
}

uint8_t lg_write_register(struct lg_slave *s, uint8_t reg, uint16_t value, uint16_t *after)
{
    uint8_t st = lg_read_register(s, reg, after);
    if (st != LEGNET_STATUS_OK)
        return st;
    if ((LEGNET_REG_READ_ONLY_MASK >> reg) & 1)
        return LEGNET_STATUS_READ_ONLY; /* the unchanged value (SPEC 6.5) */
    switch (reg) {
    case LEGNET_REG_MODE:
        if (value > LEGNET_MODE_TEST_PATTERN)
            return LEGNET_STATUS_BAD_COMMAND;
        s->mode = (uint8_t)value;
        break;
    case LEGNET_REG_SLOT:
        if (value >= LEGNET_N_SLAVES)
            return LEGNET_STATUS_BAD_COMMAND;
        s->slot = (uint8_t)value;
        break;
    case LEGNET_REG_ADC_GAIN:
        if (value == 0)
            return LEGNET_STATUS_BAD_COMMAND;
        s->gain = value;
        break;
    case LEGNET_REG_ADC_OFFSET: s->offset = value; break;
    case LEGNET_REG_CALIBRATED:
        if (value > 1)
            return LEGNET_STATUS_BAD_COMMAND;
        if (s->calibrated != value)
            lg_hal_persist(LG_EE_CALIBRATED, value, 1);
        s->calibrated = (uint8_t)value;
        break;
    default: /* CAL_n: the host's calibration, kept in EEPROM */
        if (s->cal[reg - LEGNET_REG_CAL_0] != value)
            lg_hal_persist((uint8_t)(LG_EE_CAL + 2 * (reg - LEGNET_REG_CAL_0)), value, 2);
        s->cal[reg - LEGNET_REG_CAL_0] = value;
        break;
    }
    *after = value;
    return LEGNET_STATUS_OK;
}

static void respond(struct lg_slave *s, uint8_t status, uint8_t reg, uint16_t value)
{
    uint8_t *r = s->resp;
    r[0] = (uint8_t)((s->address << 2) | status);
    r[1] = reg;
    r[2] = (uint8_t)((value >> 12) & 63);
    r[3] = (uint8_t)((value >> 6) & 63);
    r[4] = (uint8_t)(value & 63);
    uint16_t crc = lg_crc12(r, 5, s->network_id);
    r[5] = (uint8_t)(crc >> 6);
    r[6] = (uint8_t)(crc & 63);
    s->resp_active = 1;
    s->resp_cycle = s->cycle_no; /* answered from the next cycle on, one symbol per cycle (SPEC 6.4) */
}

static void execute(struct lg_slave *s, const uint8_t *m)
{
    s->mgmt_requests++;
    if (s->address >= LEGNET_BROADCAST)
        return; /* unprovisioned: not even a broadcast acts (a SLOT write would make it transmit) */
#ifdef LG_FAULT_IGNORE_COMMANDS
    return;
#endif
    uint8_t address = m[0] >> 2, op = m[0] & 3, reg = m[1];
    uint16_t value = 0, after = 0;
    if (op == LEGNET_OP_WRITE)
        value = (uint16_t)((uint16_t)m[2] << 12 | (uint16_t)m[3] << 6 | m[4]);
    if (address == LEGNET_BROADCAST) {
        if (op == LEGNET_OP_WRITE)
            lg_write_register(s, reg, value, &after);
        return; /* never answered: six answers would collide (SPEC 6.2) */
    }
    if (address != s->address)
        return;
    uint8_t st;
    if (op == LEGNET_OP_READ)
        st = lg_read_register(s, reg, &after);
    else if (op == LEGNET_OP_WRITE)
        st = lg_write_register(s, reg, value, &after);
    else {
        st = LEGNET_STATUS_BAD_COMMAND; /* reserved op (SPEC 6.6) */
        after = 0;
    }
    respond(s, st, reg, after);
}

/* one MGMT position: a data symbol, LG_MGMT_IDLE or LG_MGMT_LOST (SPEC 6.3) */
static void assemble(struct lg_slave *s, uint8_t sym)
{
    if (sym == LG_MGMT_IDLE) {
        if (s->mgmt_len)
            s->mgmt_errors++; /* truncated message */
        s->mgmt_len = 0;
        s->need_idle = 0;
        return;
    }
    if (sym == LG_MGMT_LOST) {
        if (s->mgmt_len)
            s->mgmt_errors++;
        s->mgmt_len = 0;
        s->need_idle = 1;
        return;
    }
    if (s->need_idle)
        return;
    s->mgmt_buf[s->mgmt_len++] = sym;
    uint8_t op = s->mgmt_buf[0] & 3;
    uint8_t need = op == LEGNET_OP_WRITE ? LEGNET_WRITE_LENGTH : (op == LEGNET_OP_READ ? LEGNET_READ_LENGTH : LEGNET_RESERVED_OP_LENGTH);
    if (s->mgmt_len < need)
        return;
    s->mgmt_len = 0;
    s->need_idle = 1; /* the master sends IDLE between messages */
    const uint8_t *m = s->mgmt_buf;
    if (lg_crc12(m, (uint8_t)(need - 2), s->network_id) != (uint16_t)((uint16_t)m[need - 2] << 6 | m[need - 1])) {
        s->mgmt_errors++; /* SPEC 6.5: discarded and counted */
        return;
    }
    if (op == LEGNET_OP_WRITE && m[2] > 15) {
        s->mgmt_errors++; /* a value wider than 16 bits fails the message (SPEC 6.5) */
        return;
    }
    execute(s, m);
}


/* ---- receiving (SPEC 4, 5) ---- */

static void on_sync(struct lg_slave *s, lg_ticks_t t)
{
    s->syncs++;
    s->latch = t;
    s->rx_state = RX_SEQ;
    s->adc_pending = 1;
    s->adc_done = 0;
}

/* whole cycles between two sampling instants, by the master's period as we measure it (SPEC 5.5) */
static uint16_t cycles_between(const struct lg_slave *s, lg_ticks_t from, lg_ticks_t to)
{
    uint32_t elapsed = to - from;
    uint32_t period = s->period_q4 >> 4;
    if (elapsed >= period / 2 && elapsed < period + period / 2)
        return 1; /* the usual case, without a division */
    uint32_t n = (elapsed + period / 2) / period;
    return n > 0xffffUL ? 0xffff : (uint16_t)n;
}

/* SPEC 5.9, as firmware_sim/slave.py's _network_check: locked, a sync continues the count (SEQ = last + cycles) or is
 * foreign; acquiring, LEGNET_LOCK_SYNCS syncs in consecutive cycles whose SEQs count up by one lock on (a stream that
 * misses a cycle starts over: no two networks' tables share a window of that many consecutive entries). */
static struct lg_lock_effects network_check(const struct lg_slave *s, struct lg_lock *L, uint8_t seq, uint8_t seq_ok,
                                         lg_ticks_t t)
{
    struct lg_lock_effects e = {-1, 0, 0, 0, 0, 0};
    if (L->locked) {
        uint16_t cycles = cycles_between(s, L->last_t, t);
        if (cycles <= LEGNET_LOCK_HOLD_CYCLES) {
#ifdef LG_FAULT_NO_FOREIGN_CHECK
            seq_ok = 0; /* planted: any sync a cycle on continues the count */
#endif
            if (cycles == 0 || (seq_ok && seq != (uint8_t)((L->last_seq + cycles) % LEGNET_SEQ_MODULUS))) {
                e.foreign = 1; /* not our master's count: ignored and counted */
                return e;
            }
            if (cycles > 1) {
                e.missed = (uint16_t)(cycles - 1);
                e.lost = 1; /* a management symbol may have gone with the missed sync (SPEC 6.3) */
            }
            if (!seq_ok)
                seq = (uint8_t)((L->last_seq + cycles) % LEGNET_SEQ_MODULUS); /* the flywheel (SPEC 4.3) */
            L->last_t = t;
            L->last_seq = seq;
            e.cycles = cycles;
            e.answer = (int8_t)seq;
            return e;
        }
        L->locked = 0; /* too long without a sync to count cycles exactly: acquire again */
        e.missed = (uint16_t)(cycles - 1);
        e.lost = 1;
    }
    if (!seq_ok)
        return e; /* a corrupted SEQ cannot be checked while acquiring */
    uint8_t n = 0, hit = 0xff;
    for (uint8_t i = 0; i < L->n_cand; i++) { /* keep the streams whose last sync was the cycle before, in order */
        if (cycles_between(s, L->cand[i].t, t) == 1) {
            L->cand[n] = L->cand[i];
            if (hit == 0xff && seq == (uint8_t)((L->cand[n].seq + 1) % LEGNET_SEQ_MODULUS))
                hit = n;
            n++;
        }
    }
    if (hit == 0xff) { /* a new stream; the oldest goes when all are taken */
        if (n == LG_LOCK_CANDIDATES) {
            for (uint8_t i = 1; i < n; i++)
                L->cand[i - 1] = L->cand[i];
            n--;
        }
        hit = n++;
        L->cand[hit].streak = 0;
    }
    L->n_cand = n;
    L->cand[hit].t = t;
    L->cand[hit].seq = seq;
    L->cand[hit].streak++;
    if (L->cand[hit].streak < LEGNET_LOCK_SYNCS)
        return e;
    L->locked = 1;
    L->n_cand = 0;
    L->last_t = t;
    L->last_seq = seq;
    e.acquired = 1;
    e.cycles = 1;
    e.answer = (int8_t)seq;
    return e;
}

/* the drift estimate from an accepted sync one cycle after the last (SPEC 5.5) */
static void track_period(struct lg_slave *s, uint32_t elapsed)
{
#ifdef LG_FAULT_NO_DRIFT_TRACKING
    return; /* planted: slots by our own oscillator alone */
#endif
    /* the master's period in our ticks: our oscillator's error against the master's, averaged over about 32 cycles
     * so that the master's own jitter barely moves it. The first 32 are a running mean (the first measurement taken
     * whole), not 1/32 of each from the nominal period: from nominal, the estimate kept (31/32)^n of the error n
     * cycles on, and slot 5's replies started 9 us off in the first cycles against a master 0.5 % off (4 us after 22) */
    int32_t dev = (int32_t)(elapsed * 16UL) - (int32_t)(LG_PERIOD_TICKS * 16UL);
    if (dev >= (int32_t)(LG_PERIOD_TICKS / 4) || dev <= -(int32_t)(LG_PERIOD_TICKS / 4))
        return; /* more than 1.6 % off: a stall of the master, not our oscillator */
    if (s->period_n < 32)
        s->period_n++;
    s->period_q4 = (uint32_t)((int32_t)s->period_q4 + ((int32_t)(elapsed * 16UL) - (int32_t)s->period_q4) / (int32_t)s->period_n);
    int32_t d = (int32_t)s->period_q4 - (int32_t)(LG_PERIOD_TICKS * 16UL);
    int32_t q16 = (d * 4096L) / (int32_t)LG_PERIOD_TICKS; /* (d/16) * 65536 / P */
    if (q16 > DRIFT_CLAMP_Q16)
        q16 = DRIFT_CLAMP_Q16;
    if (q16 < -DRIFT_CLAMP_Q16)
        q16 = -DRIFT_CLAMP_Q16;
    s->rate_q16 = (int16_t)q16;
}

void lg_on_adc(struct lg_slave *s, uint16_t raw)
{
    if (!s->adc_pending)
        return;
    s->adc_pending = 0;
    s->adc_done = 1;
    s->adc_raw = raw;
}

/* a delay from the sampling instant, in our ticks, corrected for the measured oscillator error (SPEC 5.5) */
static uint32_t scaled(uint32_t nominal_ticks, int16_t rate_q16)
{
    int32_t corr = ((int32_t)nominal_ticks * rate_q16) >> 16;
    return (uint32_t)((int32_t)nominal_ticks + corr);
}

static uint8_t status_symbol(uint8_t status)
{
    switch (status) {
    case LEGNET_SAMPLE_SAT_LOW: return LEGNET_SAT_LOW;
    case LEGNET_SAMPLE_SAT_HIGH: return LEGNET_SAT_HIGH;
    case LEGNET_SAMPLE_ADC_FAULT: return LEGNET_ADC_FAULT;
    default: return LEGNET_NOT_CALIBRATED;
    }
}

/* At the SEQ character: everything the cycle's replies need is known (the conversion started at SYNC finished 100 us
 * ago; registers change only in lg_mgmt, after the plan), so the plan is made here, 200 us before the sync frame
 * ends, and the end of the frame only commits it: slot 0 starts 70 us after the MGMT character's receive interrupt,
 * and the transmitter keys up 12 us before that (SPEC 5.3). Nothing here has a side effect: a frame cut after SEQ
 * leaves no trace but the counted abort (SPEC 5.7). */
static void prepare(struct lg_slave *s)
{
    struct lg_plan *p = &s->plan;
    p->n_tx = 0;
    s->next_lock = s->lock;
    s->pending = network_check(s, &s->next_lock, s->seq, s->seq_valid, s->latch);
    if (s->pending.answer < 0)
        return; /* not (yet) our network's sync: no reply, and its MGMT symbol is not ours (SPEC 5.9) */
    uint8_t seq = (uint8_t)s->pending.answer;
    uint16_t cycle_no = (uint16_t)(s->cycle_no + s->pending.cycles);
    p->latch = s->latch;
    int16_t rate = s->rate_q16;

    /* the sample (SPEC 7) */
    uint8_t have = 0, status = LEGNET_SAMPLE_OK, value = 0;
    s->next_adc_fault = s->adc_fault;
    s->next_saturated = s->saturated;
    if (s->mode == LEGNET_MODE_RUN) {
        have = 1;
        if (!s->calibrated)
            status = LEGNET_SAMPLE_NOT_CALIBRATED;
        else if (!s->adc_done) {
            status = LEGNET_SAMPLE_ADC_FAULT; /* the conversion started at SYNC never finished */
            s->next_adc_fault = 1;
        } else {
            s->next_adc_fault = 0;
            status = lg_convert(s->adc_raw, s->gain, s->offset, &value);
        }
        s->next_saturated = status == LEGNET_SAMPLE_SAT_LOW || status == LEGNET_SAMPLE_SAT_HIGH;
    } else if (s->mode == LEGNET_MODE_TEST_PATTERN) {
        have = 1;
        value = (uint8_t)((LEGNET_PATTERN_SEQ_FACTOR * seq + LEGNET_PATTERN_ADDRESS_FACTOR * s->address
                           + LEGNET_PATTERN_CONSTANT) & LEGNET_SAMPLE_MAX);
    }
    if (have && s->slot < LEGNET_N_SLAVES) {
        uint8_t slot = s->slot;
#ifdef LG_FAULT_WRONG_SLOT
        slot = (uint8_t)((slot + 1) % LEGNET_N_SLAVES);
#endif
        struct lg_tx *tx = &p->tx[p->n_tx++];
        tx->kind = LG_TX_SAMPLE;
        tx->len = LEGNET_REPLY_SYMBOLS;
        tx->delay = scaled(s->slot_ticks[slot] + LG_TICKS(LG_FAULT_LATE_US * 1000UL), rate);
        if (status == LEGNET_SAMPLE_OK) {
            for (uint8_t i = 0; i < LEGNET_REPLY_SYMBOLS; i++) /* most significant symbol first (SPEC 7.1) */
                tx->data[i] = lg_encode((uint8_t)(value >> (6 * (LEGNET_REPLY_SYMBOLS - 1 - i))));
        } else {
            tx->data[0] = status_symbol(status); /* a status, padded with IDLE (SPEC 7.3) */
            for (uint8_t i = 1; i < LEGNET_REPLY_SYMBOLS; i++)
                tx->data[i] = LEGNET_IDLE;
        }
    }
    /* the response symbol due in this cycle, for a request completed in an earlier one (SPEC 6.4) */
    if (s->resp_active && !s->pending.acquired) {
        uint16_t j = (uint16_t)(cycle_no - s->resp_cycle - 1);
        if (j < LEGNET_RESPONSE_LENGTH) {
            struct lg_tx *tx = &p->tx[p->n_tx++];
            tx->kind = LG_TX_MGMT;
            tx->len = 1;
            tx->delay = scaled(s->slot_ticks[LEGNET_N_SLAVES], rate);
            tx->data[0] = lg_encode(s->resp[j]);
        }
    }
    p->rx_on_delay = scaled(LG_TICKS(LEGNET_COLLECT_DELAY_NS), rate);
}

/* the MGMT character ended the sync frame: commit the prepared cycle (quickly: slot 0 keys up 58 us after this
 * interrupt); LG_RX_FRAME if it is answered. The rest waits for lg_mgmt, which runs preemptible. */
static uint8_t end_of_frame(struct lg_slave *s, uint8_t sym)
{
    uint8_t mgmt;
    if (sym == LEGNET_SYM_IDLE)
        mgmt = LG_MGMT_IDLE;
    else if (sym >= 64) {
        if (sym == LEGNET_DECODE_INVALID)
            s->rx_errors++;
        mgmt = LG_MGMT_LOST;
    } else
        mgmt = sym;
    s->elapsed = s->latch - s->lock.last_t;
    s->was_locked = s->lock.locked;
    s->lock = s->next_lock;
    s->mgmt_symbol = s->pending.answer < 0 ? LG_MGMT_NONE : mgmt;
    if (s->pending.answer < 0)
        return LG_RX_IGNORED;
    s->cycle_no = (uint16_t)(s->cycle_no + s->pending.cycles);
    s->adc_fault = s->next_adc_fault;
    s->saturated = s->next_saturated;
    return LG_RX_FRAME;
}

uint8_t lg_completes_answer(const struct lg_slave *s, lg_ticks_t t_end)
{
    return s->rx_state == RX_MGMT && s->pending.answer >= 0 && (uint32_t)(t_end - s->last_char_end) <= GAP_TICKS;
}

uint8_t lg_on_char(struct lg_slave *s, uint8_t byte, uint8_t framing_error, lg_ticks_t t_end)
{
    if (s->rx_state != RX_HUNT && (uint32_t)(t_end - s->last_char_end) > GAP_TICKS) {
        s->rx_state = RX_HUNT; /* a truncated sync frame: no reply this cycle (SPEC 5.7) */
        assemble(s, LG_MGMT_LOST);
    }
    s->last_char_end = t_end;
    uint8_t sym = framing_error ? LEGNET_DECODE_INVALID : lg_decode(byte);
    switch (s->rx_state) {
    case RX_HUNT:
        if (sym == LEGNET_DECODE_INVALID)
            s->rx_errors++; /* counted, otherwise ignored (SPEC 9.2) */
        else if (sym == LEGNET_SYM_SYNC) {
            on_sync(s, t_end);
            return LG_RX_SYNC;
        }
        return LG_RX_NOTHING;
    case RX_SEQ:
        if (sym == LEGNET_SYM_SYNC) {
            /* SEQ is never SYNC: the real SYNC after a preamble hit into SYNC (PRE 0xf0 and SYNC 0xd8 are two bits
             * apart): the frame restarts here, latching (and converting) at this SYNC (SPEC 4.2) */
            on_sync(s, t_end);
            return LG_RX_SYNC;
        }
        if (sym == LEGNET_DECODE_INVALID)
            s->rx_errors++;
        s->seq_valid = sym < 64;
        s->seq = s->seq_valid ? s->dewhiten[sym] : 0; /* SPEC 4.5 */
        s->rx_state = RX_MGMT;
        prepare(s);
        return LG_RX_NOTHING;
    default:
        s->rx_state = RX_HUNT; /* the sync frame is complete */
        return end_of_frame(s, sym);
    }
}

void lg_mgmt(struct lg_slave *s)
{
    struct lg_lock_effects *e = &s->pending;
    s->foreign_syncs = (uint16_t)(s->foreign_syncs + e->foreign);
    s->syncs_missed = (uint16_t)(s->syncs_missed + e->missed); /* SPEC 9.3 */
    if (e->lost)
        assemble(s, LG_MGMT_LOST);
    if (e->answer >= 0) {
        if (e->acquired)
            s->resp_active = 0; /* a response from before the lock was lost has no cycles left */
        else if (s->was_locked && e->cycles == 1)
            track_period(s, s->elapsed);
        for (uint8_t i = 0; i < s->plan.n_tx; i++)
            if (s->plan.tx[i].kind == LG_TX_SAMPLE)
                s->replies++;
        if (s->resp_active && (uint16_t)(s->cycle_no - s->resp_cycle - 1) >= LEGNET_RESPONSE_LENGTH - 1)
            s->resp_active = 0; /* done, or the symbols' cycles have passed (missed syncs skip them) */
    }
    *e = (struct lg_lock_effects){-1, 0, 0, 0, 0, 0};
    uint8_t sym = s->mgmt_symbol;
    s->mgmt_symbol = LG_MGMT_NONE;
    if (sym != LG_MGMT_NONE)
        assemble(s, sym); /* a request completed here acts after this cycle's sample (SPEC 6.7) */
}
