/* master_sim: master_core.c driven by text lines on stdin, for the differential test against legnet/master.py and
 * the host-side reader (tests/test_avr_master.py). Times are ns and must be whole ticks (F_CPU); the core sees ticks.
 *   init NETWORK_ID T_FIRST_NS RESET_CAUSE   power-up: the first lead-in sync is due at T_FIRST_NS
 *   sync T_NS                                the sync due now goes out at T_NS: prints "tx K HEX" or "overrun K"
 *   rx BYTE FE T_FIRST_NS                    a radio character whose first bit was at T_FIRST_NS
 *   close                                    close the open cycle (its collect time has passed)
 *   host HEX                                 bytes from the host
 *   drain                                    print "host HEX" of every byte waiting for the host line (nothing: "host -")
 *   counters                                 print "counters OVERRUNS STRAY DROPPED HOST_BAD HOST_OVERFLOW RADIO_OVERFLOW" */
#include <stdio.h>
#include <string.h>

#include "master_core.h"

static unsigned long long ns_to_ticks(unsigned long long t) { return t * (F_CPU / 1000000ULL) / 1000ULL; }

int main(void)
{
    static struct lgm_master m;
    static char line[8192];
    while (fgets(line, sizeof line, stdin)) {
        unsigned a, b, c;
        unsigned long long t;
        char hex[8192];
        if (sscanf(line, "init %u %llu %u", &a, &t, &b) == 3) {
            lgm_init(&m, (uint16_t)a, (lgm_ticks_t)ns_to_ticks(t), (uint8_t)b);
        } else if (sscanf(line, "sync %llu", &t) == 1) {
            uint8_t out[LEGNET_SYNC_CHARS];
            long k = (long)m.k;
            uint8_t n = lgm_sync_frame(&m, (lgm_ticks_t)ns_to_ticks(t), out);
            if (n == 0)
                printf("overrun %ld\n", k);
            else {
                printf("tx %ld ", k);
                for (uint8_t i = 0; i < n; i++)
                    printf("%02x", out[i]);
                printf("\n");
            }
        } else if (sscanf(line, "rx %u %u %llu", &a, &b, &t) == 3) {
            lgm_rx_char(&m, (uint8_t)a, (uint8_t)b, (lgm_ticks_t)ns_to_ticks(t));
        } else if (strncmp(line, "close", 5) == 0) {
            lgm_close_cycle(&m);
        } else if (sscanf(line, "host %8191s", hex) == 1) {
            for (size_t i = 0; hex[i] && hex[i + 1]; i += 2) {
                sscanf(hex + i, "%2x", &c);
                lgm_host_rx(&m, (uint8_t)c);
            }
        } else if (strncmp(line, "drain", 5) == 0) {
            uint8_t byte;
            int any = 0;
            printf("host ");
            while (lgm_host_pop(&m, &byte)) {
                printf("%02x", byte);
                any = 1;
            }
            printf(any ? "\n" : "-\n");
        } else if (strncmp(line, "counters", 8) == 0) {
            printf("counters %lu %lu %lu %lu %lu %lu\n", (unsigned long)m.c.overruns, (unsigned long)m.c.stray,
                   (unsigned long)m.c.dropped, (unsigned long)m.c.host_bad, (unsigned long)m.c.host_overflow,
                   (unsigned long)m.c.radio_overflow);
        } else {
            fprintf(stderr, "master_sim: bad line: %s", line);
            return 2;
        }
        fflush(stdout);
    }
    return 0;
}
