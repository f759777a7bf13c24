/* slave_core.h: the LegNet slave's protocol logic, portable C (no hardware access).
 *
 * The same state machine as firmware_sim/slave.py, in C for a small MCU: it is given each received character with the
 * time its stop bit ended (in ticks of the MCU's free-running timer) and the ADC's raw conversion, and answers with a
 * plan for the cycle: which characters to send at which delay from the sampling instant, and when the receiver may be
 * switched back on. The hardware layer (main_avr.c) owns the UART, the ADC, the timer and the EEPROM; the host unit
 * tests (tests/test_core.c) drive this file directly. Clauses cite protocol/SPEC.md.
 */
#ifndef LEGNET_SLAVE_CORE_H
#define LEGNET_SLAVE_CORE_H

#include <stdint.h>

#include "board.h"
#include "legnet_protocol.h"
#include "seq_whitening.h"

typedef uint32_t lg_ticks_t; /* free-running timer ticks (F_CPU), wrapping; only differences are used */

/* ns -> ticks at compile time (exact for the defaults: 62.5 ns per tick at 16 MHz) */
#define LG_TICKS(ns) ((uint32_t)(((uint64_t)(ns) * (uint64_t)F_CPU + 500000000ULL) / 1000000000ULL))
/* ns -> ticks in 32-bit arithmetic, for values known only at run time (F_CPU a whole number of MHz) */
#define LG_TICKS32(ns) ((uint32_t)(ns) / 1000UL * (F_CPU / 1000000UL) + (uint32_t)(ns) % 1000UL * (F_CPU / 1000000UL) / 1000UL)
/* the cycle period in ticks, rounded: 53333 at 300 Hz and 16 MHz (SPEC 5.1) */
#define LG_PERIOD_TICKS \
    ((uint32_t)(((uint64_t)F_CPU * LEGNET_PERIOD_NS_NUM + 500000000ULL * LEGNET_PERIOD_NS_DEN) / (1000000000ULL * LEGNET_PERIOD_NS_DEN)))

/* what a received character did (lg_on_char's result) */
enum lg_rx_event {
    LG_RX_NOTHING = 0,
    LG_RX_SYNC = 1,  /* a SYNC: the sampling instant is its stop bit's end; the HAL starts the ADC now (SPEC 5.2) */
    LG_RX_FRAME = 2, /* a complete sync frame of our network, locked: lg_plan holds the cycle's transmissions (SPEC 5.7) */
    LG_RX_IGNORED = 3, /* a complete sync frame that is not answered: foreign, or the lock not yet acquired (SPEC 5.9) */
};

enum lg_tx_kind { LG_TX_SAMPLE = 1, LG_TX_MGMT = 2 };

struct lg_tx {
    uint32_t delay; /* first bit, in ticks after the sampling instant */
    uint8_t len;
    uint8_t kind;
    uint8_t data[LEGNET_REPLY_SYMBOLS > 1 ? LEGNET_REPLY_SYMBOLS : 1];
};

/* a cycle's plan: transmissions in time order, then the receiver back on (SPEC 5.6) */
struct lg_plan {
    lg_ticks_t latch; /* the sampling instant */
    uint8_t n_tx;
    struct lg_tx tx[2];
    uint32_t rx_on_delay;
};

/* what the firmware keeps in EEPROM (board.h has the layout) */
struct lg_persist {
    uint8_t address;        /* unit address 0..14 (SPEC 6.2), or LG_UNPROVISIONED: never transmits */
    uint16_t network_id;    /* 0..4095 (SPEC 4.5) */
    uint8_t calibrated;     /* CALIBRATED (SPEC 6.7) */
    uint16_t factory_offset; /* ADC_OFFSET at power-up, signed Q12.4 counts (SPEC 6.8) */
    uint16_t cal[LEGNET_N_CAL_REGISTERS];
    uint16_t resets; /* RESETS: the hardware layer's count of watchdog and brown-out resets (SPEC 6.7) */
};

/* the network lock (SPEC 5.9): the last accepted sync, or while acquiring, the sync streams that might be ours */
#define LG_LOCK_CANDIDATES 4 /* as firmware_sim/slave.py: own and foreign syncs may interleave */
struct lg_lock {
    uint8_t locked;
    uint8_t last_seq;
    lg_ticks_t last_t;
    uint8_t n_cand;
    struct {
        lg_ticks_t t;
        uint8_t seq, streak;
    } cand[LG_LOCK_CANDIDATES];
};

/* what a sync does to the lock: worked out on a copy at the SEQ character, applied when the frame completes */
struct lg_lock_effects {
    int8_t answer;   /* this cycle's SEQ if the sync is ours and we are locked on it, else -1 */
    uint16_t cycles; /* since the last accepted sync, when accepted */
    uint16_t missed; /* cycles without a sync, for SYNCS_MISSED */
    uint8_t foreign, lost, acquired;
};

struct lg_slave {
    uint8_t address;
    /* registers (SPEC 6.7) */
    uint8_t mode, slot, calibrated, saturated, adc_fault;
    uint16_t gain, offset;
    uint16_t cal[LEGNET_N_CAL_REGISTERS];
    uint16_t syncs_missed, rx_errors, mgmt_errors, foreign_syncs;
    uint16_t network_id;
    uint16_t resets;
    uint8_t dewhiten[LEGNET_SEQ_MODULUS]; /* data symbol -> SEQ: the inverse of the network's permutation (SPEC 4.5) */
    uint16_t syncs, replies, mgmt_requests; /* diagnostics, not registers */
    /* receiver (SPEC 4, 5.7) */
    uint8_t rx_state;
    lg_ticks_t last_char_end;
    lg_ticks_t latch;
    struct lg_lock lock;
    uint8_t seq, seq_valid; /* this frame's SEQ character (de-whitened) */
    uint16_t cycle_no;      /* cycles counted from accepted sync to accepted sync (missed ones included) */
    /* oscillator drift: the master's cycle period measured in our ticks, Q4 (SPEC 5.5) */
    uint32_t period_q4;
    uint8_t period_n; /* periods averaged so far, up to 32: the first 32 are a running mean, then 1/32 of each */
    int16_t rate_q16; /* measured / nominal - 1, Q16: slot delays are scaled by it */
    /* ADC: the conversion started at this cycle's SYNC */
    uint8_t adc_pending, adc_done;
    uint16_t adc_raw;
    /* management (SPEC 6.3-6.5) */
    uint8_t mgmt_symbol; /* this cycle's MGMT position: 0..63, LG_MGMT_IDLE or LG_MGMT_LOST */
    uint8_t mgmt_buf[LEGNET_WRITE_LENGTH];
    uint8_t mgmt_len, need_idle;
    uint8_t resp[LEGNET_RESPONSE_LENGTH];
    uint8_t resp_active;
    uint16_t resp_cycle; /* cycle_no of the cycle that completed the request */
    struct lg_plan plan; /* made at the SEQ character, committed at MGMT */
    struct lg_lock next_lock; /* the lock as it will be if the frame completes */
    struct lg_lock_effects pending;
    uint32_t elapsed;         /* ticks since the last accepted sync, for the drift estimate */
    uint8_t was_locked;
    uint8_t next_adc_fault, next_saturated;
    uint32_t slot_ticks[LEGNET_N_REPLY_SLOTS]; /* LEGNET_SLOT_DELAY_NS in ticks */
};

#define LG_MGMT_IDLE 0x80u
#define LG_MGMT_LOST 0x81u
#define LG_MGMT_NONE 0x82u /* nothing to feed: the sync was not answered */

/* the hardware layer persists a register: offset into the EEPROM layout (board.h), `size` bytes (1 or 2) of value,
 * little-endian */
void lg_hal_persist(uint8_t offset, uint16_t value, uint8_t size);

void lg_init(struct lg_slave *s, const struct lg_persist *p);
/* a received character; t_end: its stop bit's end; framing_error: the UART saw a bad stop bit (SPEC 3.4) */
uint8_t lg_on_char(struct lg_slave *s, uint8_t byte, uint8_t framing_error, lg_ticks_t t_end);
/* 1 if a character ending at t_end completes a sync frame that is answered (lg_on_char will return LG_RX_FRAME
 * with the plan as it is now): the HAL may arm the plan before handing the character over (slot 0 is close) */
uint8_t lg_completes_answer(const struct lg_slave *s, lg_ticks_t t_end);
/* the ADC conversion started at LG_RX_SYNC has finished (10-bit raw code) */
void lg_on_adc(struct lg_slave *s, uint16_t raw);
/* after LG_RX_FRAME (once the plan is armed) or LG_RX_IGNORED: counters, the drift estimate and the management path
 * (may run with interrupts enabled) */
void lg_mgmt(struct lg_slave *s);

/* pure helpers, exposed for the unit tests */
uint16_t lg_crc12(const uint8_t *symbols, uint8_t n, uint16_t init);
uint8_t lg_decode(uint8_t byte);
uint8_t lg_encode(uint8_t value);
/* raw 10-bit ADC code -> sample status and 6-bit value with the ADC_GAIN / ADC_OFFSET registers (board.h) */
uint8_t lg_convert(uint16_t raw, uint16_t gain_q12, uint16_t offset_q4, uint8_t *value);
uint8_t lg_read_register(struct lg_slave *s, uint8_t reg, uint16_t *value);
uint8_t lg_write_register(struct lg_slave *s, uint8_t reg, uint16_t value, uint16_t *after);

#endif
