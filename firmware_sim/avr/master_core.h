/* master_core.h: the LegNet master's protocol logic, portable C (no hardware access).
 *
 * The cycle of legnet/master.py in C for the master MCU (SPEC 8, 12): the 300 Hz schedule on an absolute grid of timer
 * ticks, the sync frames with their SEQ and management symbol, the classification of every received frame by its first
 * bit against the slot windows, the management transactions with their retries, and both directions of the host
 * serial line (COBS frames with a CRC-16, SPEC 12). The hardware layer (main_master_avr.c) owns the timer, the two
 * USARTs and the key pin: it asks when the next sync is due, sends what lgm_sync_frame gives, hands every received
 * radio character over with the time of its first bit, closes the cycle after lgm_collect_at(), feeds host bytes in
 * and drains lgm_host_pop(). The host unit tests (tests/test_master.c) and the differential test against the Python
 * master (tests/master_sim.c, tests/test_avr_master.py) drive this file directly. Clauses cite protocol/SPEC.md.
 */
#ifndef LEGNET_MASTER_CORE_H
#define LEGNET_MASTER_CORE_H

#include <stdint.h>

#include "legnet_protocol.h"

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

typedef uint32_t lgm_ticks_t; /* free-running timer ticks (F_CPU), wrapping; only differences are used */

#define LGM_TICKS(ns) ((uint32_t)(((uint64_t)(ns) * (uint64_t)F_CPU + 500000000ULL) / 1000000000ULL))
/* the cycle period as a fraction of ticks, LGM_PERIOD_NUM / LGM_PERIOD_DEN (160000000 / 3000 at 16 MHz, 300 Hz) */
#define LGM_PERIOD_NUM ((uint64_t)F_CPU * LEGNET_PERIOD_NS_NUM / 1000ULL)
#define LGM_PERIOD_DEN (1000000ULL * LEGNET_PERIOD_NS_DEN)

/* SPEC 12 */
#define LGM_HOST_VERSION 1
#define LGM_FIRMWARE_ID 0x4d41u /* 'M' 'A': the AVR reference master */
#define LGM_MAX_BODY 64
#define LGM_MAX_CHUNK (LGM_MAX_BODY + 2 + 1) /* BODY, CRC16, one COBS code byte (a body under 254 bytes) */
#define LGM_T_HELLO 0x48
#define LGM_T_CYCLE 0x43
#define LGM_T_MGMT 0x4d
#define LGM_T_COUNTERS 0x45
#define LGM_T_HELLO_REQ 0x68
#define LGM_T_READ 0x72
#define LGM_T_WRITE 0x77
#define LGM_T_COUNTERS_REQ 0x65
#define LGM_HELLO_LEN 17 /* BODY lengths, type byte included */
#define LGM_CYCLE_LEN (7 + 2 * LEGNET_N_SLAVES)
#define LGM_MGMT_LEN 10
#define LGM_COUNTERS_LEN 29
/* MGMT_RESULT RESULT (SPEC 12.4) */
#define LGM_RESULT_OK 0
#define LGM_RESULT_FAILED 1
#define LGM_RESULT_QUEUE_FULL 2
#define LGM_RESULT_INVALID 3
#define LGM_RESULT_BROADCAST 4

#define LGM_MGMT_QUEUE 4 /* requests waiting (SPEC 12.4) */
#define LGM_MGMT_SLOTS (LGM_MGMT_QUEUE + 1) /* and one for a retry put back in front */
#define LGM_CYCLE_HZ ((uint16_t)(1000000000ULL * LEGNET_PERIOD_NS_DEN / LEGNET_PERIOD_NS_NUM))
#define LGM_RETRIES 2 /* SPEC 6.9 */
#define LGM_MAX_FRAMES 16 /* radio frames kept per cycle; more are counted in radio_overflow */
#ifndef LGM_HOST_TX_RING
#define LGM_HOST_TX_RING 2048 /* a power of two: 0.3 s of records (SPEC 12.1) */
#endif
/* consecutive characters form one frame when the next starts within a quarter bit of the previous one's stop bit end
 * (a transmitter writes a frame's characters back to back); a reply late by its whole window (15 us) still leaves the
 * next slot's reply 15 us after it, a frame of its own */
#define LGM_FRAME_GAP_TICKS LGM_TICKS(LEGNET_BIT_NS / 4)

struct lgm_frame {
    lgm_ticks_t first; /* the first character's first bit */
    lgm_ticks_t end;   /* the last character's stop bit end */
    uint8_t len;       /* characters (may exceed the bytes kept) */
    uint8_t data[LEGNET_REPLY_SYMBOLS];
};

struct lgm_request {
    uint8_t tag, addr, op, reg;
    uint16_t value;
    uint8_t attempts; /* times sent so far */
};

struct lgm_counters {
    uint32_t overruns, stray, dropped, host_bad, host_overflow, radio_overflow;
};

struct lgm_master {
    uint16_t network_id;
    uint8_t whiten[LEGNET_SEQ_MODULUS];
    uint8_t reset_cause;
    /* the schedule (SPEC 5.1, 8.1): cycle k's deadline, on the absolute grid */
    int32_t k;            /* the cycle whose sync is due next (negative: the lead-in) */
    lgm_ticks_t deadline; /* its deadline */
    uint32_t frac;        /* the grid's remainder, in 1/LGM_PERIOD_DEN ticks */
    /* the cycle being collected */
    uint8_t open;
    int32_t open_k;
    lgm_ticks_t t_sync, open_deadline;
    uint16_t lateness;
    struct lgm_frame frames[LGM_MAX_FRAMES];
    uint8_t n_frames;
    /* management (SPEC 6.3-6.9) */
    struct lgm_request queue[LGM_MGMT_SLOTS];
    uint8_t q_head, q_len;
    uint8_t busy; /* a transaction is current */
    struct lgm_request cur;
    uint8_t symbols[LEGNET_WRITE_LENGTH], n_symbols, sent;
    int32_t last_cycle;
    uint8_t reply[LEGNET_RESPONSE_LENGTH], n_reply;
    uint8_t idle_before_next;
    int32_t hold_until;
    /* counters and results */
    struct lgm_counters c;
    uint32_t cycles; /* records emitted */
    uint16_t since_counters; /* records since the last COUNTERS */
    /* host line: transmit ring (whole frames only), receive chunk */
    uint8_t tx[LGM_HOST_TX_RING];
    volatile uint16_t tx_head, tx_tail; /* tx_head: written by lgm_*, tx_tail: by lgm_host_pop */
    uint8_t rx[LGM_MAX_CHUNK + 1];
    uint8_t rx_len, rx_bad;
};

/* timing constants in ticks, from the generated header (SPEC 5.3-5.8) */
#define LGM_LATCH_TICKS LGM_TICKS(LEGNET_LATCH_OFFSET_NS)
#define LGM_COLLECT_TICKS LGM_TICKS(LEGNET_LATCH_OFFSET_NS + LEGNET_MGMT_SLOT_DELAY_NS + LEGNET_HALF_WINDOW_NS + LEGNET_CHAR_NS)

/* power-up: cycle -(LOCK_SYNCS - 1) (the lead-in, SPEC 8.1) is due at t_first; a HELLO is queued for the host */
void lgm_init(struct lgm_master *m, uint16_t network_id, lgm_ticks_t t_first, uint8_t reset_cause);
static inline lgm_ticks_t lgm_next_deadline(const struct lgm_master *m) { return m->deadline; }
/* at the deadline (now: when the sync's first bit goes out): the sync frame to send, its length (0: the cycle is an
 * overrun, skipped and recorded as such, SPEC 8.1). A cycle still open is closed first. */
uint8_t lgm_sync_frame(struct lgm_master *m, lgm_ticks_t now, uint8_t out[LEGNET_SYNC_CHARS]);
/* the HAL prepared the sync ahead (lgm_sync_frame with now = its deadline) and it went out at t_sent: the windows
 * count from there, and the lateness is t_sent minus the deadline (SPEC 8.1, 8.3). Before any character is handed in. */
void lgm_sync_sent(struct lgm_master *m, lgm_ticks_t t_sent);
/* a radio character whose first bit (start bit edge) was at t_first; framing_error: its stop bit read as space */
void lgm_rx_char(struct lgm_master *m, uint8_t byte, uint8_t framing_error, lgm_ticks_t t_first);
/* when the open cycle has everything (SPEC 8.2); lgm_close_cycle once every character received by then is in */
static inline uint8_t lgm_is_open(const struct lgm_master *m) { return m->open; }
static inline lgm_ticks_t lgm_collect_at(const struct lgm_master *m) { return m->t_sync + LGM_COLLECT_TICKS; }
void lgm_close_cycle(struct lgm_master *m);
/* the host line: a received byte; the next byte to send (1) or nothing (0) */
void lgm_host_rx(struct lgm_master *m, uint8_t byte);
uint8_t lgm_host_pop(struct lgm_master *m, uint8_t *byte);
/* bytes waiting for the host line */
uint16_t lgm_host_pending(const struct lgm_master *m);
/* the HAL counts radio characters it lost (its receive queue full) */
static inline void lgm_radio_lost(struct lgm_master *m, uint8_t n) { m->c.radio_overflow += n; }
static inline void lgm_host_lost(struct lgm_master *m, uint8_t n) { m->c.host_overflow += n; }

/* pure helpers, exposed for the unit tests */
uint16_t lgm_crc16(const uint8_t *p, uint8_t n);
uint16_t lgm_crc12(const uint8_t *symbols, uint8_t n, uint16_t init);
uint8_t lgm_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out); /* returns the encoded length (no 0x00) */
int16_t lgm_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out);  /* decoded length, -1 if malformed */
/* classify one received frame (offset of its first bit from the sync's first bit, in ticks): its slot 0..N_SLAVES
 * (N_SLAVES: the management slot) or -1 (stray), on time or not (SPEC 5.4, 8.2) */
int8_t lgm_slot_of(int32_t offset, uint8_t *on_time);
/* a sample reply's status and value (SPEC 7.4): LEGNET_SAMPLE_CORRUPT if it does not decode */
uint8_t lgm_decode_sample(const struct lgm_frame *f, uint16_t *value);

#endif
