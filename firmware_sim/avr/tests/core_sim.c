/* core_sim: slave_core.c driven by text lines on stdin, for the differential test against firmware_sim/slave.py
 * (tests/test_avr_firmware.py). Times are ns; the core sees ticks (F_CPU); the test keeps them whole ticks.
 *   init ADDRESS CALIBRATED FACTORY_OFFSET NETWORK_ID   power-up with this EEPROM
 *   rx BYTE T_END_NS FE                         a character whose stop bit ended at T_END_NS
 *   adc RAW                                     the conversion started at the last SYNC finished
 *   reg R                                       print "reg R STATUS VALUE"
 * After a complete sync frame it prints "tx KIND T_START_NS HEX" per transmission and "rxon T_NS". */
#include <stdio.h>
#include <string.h>

#include "slave_core.h"

void lg_hal_persist(uint8_t offset, uint16_t value, uint8_t size) { printf("persist %u %u %u\n", offset, value, size); }

static long long ticks_to_ns(unsigned long long t) { return (long long)(t * 1000000000ULL / F_CPU); }

int main(void)
{
    static struct lg_slave s;
    char line[256];
    while (fgets(line, sizeof line, stdin)) {
        unsigned a, b, c, d;
        unsigned long long t;
        if (sscanf(line, "init %u %u %u %u", &a, &b, &c, &d) == 4) {
            struct lg_persist p = {.address = (uint8_t)a, .calibrated = (uint8_t)b, .factory_offset = (uint16_t)c,
                                   .network_id = (uint16_t)d};
            lg_init(&s, &p);
        } else if (sscanf(line, "rx %u %llu %u", &a, &t, &b) == 3) {
            unsigned long long ticks = t * (F_CPU / 1000000ULL) / 1000ULL;
            uint8_t ev = lg_on_char(&s, (uint8_t)a, (uint8_t)b, (lg_ticks_t)ticks);
            if (ev == LG_RX_IGNORED)
                lg_mgmt(&s);
            if (ev == LG_RX_FRAME) {
                for (uint8_t i = 0; i < s.plan.n_tx; i++) {
                    const struct lg_tx *x = &s.plan.tx[i];
                    printf("tx %s %lld ", x->kind == LG_TX_SAMPLE ? "sample" : "mgmt",
                           ticks_to_ns(ticks - (uint32_t)(ticks - s.plan.latch) + x->delay));
                    for (uint8_t k = 0; k < x->len; k++)
                        printf("%02x", x->data[k]);
                    printf("\n");
                }
                printf("rxon %lld\n", ticks_to_ns(ticks - (uint32_t)(ticks - s.plan.latch) + s.plan.rx_on_delay));
                lg_mgmt(&s);
            }
        } else if (sscanf(line, "adc %u", &a) == 1) {
            lg_on_adc(&s, (uint16_t)a);
        } else if (sscanf(line, "reg %u", &a) == 1) {
            uint16_t v;
            uint8_t st = lg_read_register(&s, (uint8_t)a, &v);
            printf("reg %u %u %u\n", a, st, v);
        }
        fflush(stdout);
    }
    return 0;
}
