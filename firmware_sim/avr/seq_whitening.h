/* seq_whitening.h: the network's SEQ permutation (SPEC 4.5, protocol/identity.py), shared by the slave (slave_core.c) and
 * the master (master_core.c) so that both whiten SEQ with one piece of code. Portable C, no hardware access. */
#ifndef LEGNET_SEQ_WHITENING_H
#define LEGNET_SEQ_WHITENING_H

#include <stdint.h>

#include "legnet_protocol.h"

/* table[s] is the data symbol SEQ s goes on air as on network network_id */
static inline void legnet_seq_whitening(uint16_t network_id, uint8_t table[LEGNET_SEQ_MODULUS])
{
    for (uint8_t i = 0; i < LEGNET_SEQ_MODULUS; i++)
        table[i] = i;
    if (network_id == 0)
        return; /* network 0: protocol 1.0's SEQ */
    uint16_t x = LEGNET_XORSHIFT_SEED ^ network_id;
    for (uint8_t i = LEGNET_SEQ_MODULUS - 1; i >= 1; i--) { /* Fisher-Yates driven by xorshift16 (7, 9, 8) */
        x ^= (uint16_t)(x << 7);
        x ^= x >> 9;
        x ^= (uint16_t)(x << 8);
        uint8_t j = (uint8_t)(x % (uint16_t)(i + 1));
        uint8_t tmp = table[i];
        table[i] = table[j];
        table[j] = tmp;
    }
}

#endif
