/* check.h: the unit tests' CHECK (tests/test_core.c, tests/test_master.c): counts what passed and failed and prints
 * one line per failure; each test prints "DONE <passed> <failed>" at its end (make test). */
#ifndef LEGNET_TESTS_CHECK_H
#define LEGNET_TESTS_CHECK_H

#include <stdio.h>

static unsigned passed, failed;
#if defined(__AVR__) /* 2 KB of RAM: the message stays in flash, without the expression */
#include <avr/pgmspace.h>
#define REPORT(line, text) printf_P(PSTR("FAIL line %d\n"), line)
#else
#define REPORT(line, text) printf("FAIL line %d: %s\n", line, text)
#endif
#define CHECK(cond)                  \
    do {                             \
        if (cond)                    \
            passed++;                \
        else {                       \
            failed++;                \
            REPORT(__LINE__, #cond); \
        }                            \
    } while (0)

#endif
