/* harness_io.h: what the simavr harnesses (legnet_avr_board.c, legnet_avr_master.c, legnet_uno.c) do alike: write
 * records to their peer on stdout, read the monotonic clock, and the simavr callbacks that keep the emulation paced by
 * the harness, not by simavr. Each harness is one translation unit: these are static inline, each takes what it uses. */
#ifndef LEGNET_HARNESS_IO_H
#define LEGNET_HARNESS_IO_H

#include <errno.h>
#include <stdint.h>
#include <stdlib.h>
#include <time.h>
#include <unistd.h>

#include <simavr/sim_avr.h>

/* all of buf to stdout; the process ends (status 0) when the peer went away */
static inline void write_all(const void *buf, size_t n)
{
    const uint8_t *p = buf;
    while (n) {
        ssize_t k = write(1, p, n);
        if (k < 0) {
            if (errno == EINTR)
                continue;
            exit(0); /* our peer went away */
        }
        p += k;
        n -= (size_t)k;
    }
}

static inline int64_t mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* simavr's sleep callback: simavr would pace a sleeping core on the wall clock; the harness paces it, never usleep */
static inline void no_sleep(avr_t *avr, avr_cycle_count_t how_long) { (void)avr; (void)how_long; }

/* a cycle timer that only stops avr_run there (a sleeping core wakes at the target, not later); never again */
static inline avr_cycle_count_t stop_here(avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr; (void)when; (void)param;
    return 0;
}

#endif
