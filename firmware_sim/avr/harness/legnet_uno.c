/* legnet_uno: an emulated Arduino Uno on libsimavr, its USB serial port a pty (docs/hil.md "Flashing").
 *
 * An ATmega328P at 16 MHz with a bootloader (the Intel HEX given, e.g. the Uno's Optiboot) in its boot section and the
 * reset vector there (BOOTRST programmed, the Uno's high fuse 0xDE), the application flash blank (0xff) unless an ELF
 * is given too, UART0 bridged to a pseudo-terminal, and the emulation paced on the wall clock (never faster: the
 * bootloader's 1 s watchdog window is a wall-clock second, as a host program such as avrdude expects).
 *
 * The reset line. On a Uno the USB serial chip's DTR (or RTS) goes through a 100 nF capacitor to RESET: opening the
 * port asserts DTR and resets the board, which is how avrdude's `arduino` programmer gets the bootloader's attention
 * (it also pulses DTR/RTS itself). A pty has no modem lines, so here the harness resets the MCU when the pty's slave
 * side is opened (seen as the master's hang-up clearing), an external reset (MCUSR.EXTRF): the bootloader then waits
 * for the programmer, as on the board. What differs: a pulse of DTR/RTS with the port held open does not reset this
 * board (avrdude's own pulse fails on a pty and is only a warning), only an open does; and closing the port does
 * nothing (on the board too). Power-on is a reset with PORF, after which Optiboot starts the application at once.
 *
 * Prints one line when ready, "pty PATH", then runs until SIGTERM / SIGINT or stdin closes (a 'C' on stdin is
 * answered "cycles N pc 0xADDR": how far the emulation has run, and where the core is), and at the end prints one
 * JSON object: resets by cause, the cycles run, whether the application (below the boot section) was running, and with
 * --eeprom-out FILE it writes the EEPROM (1 KB) there as hex, the form legnet-avr-board --eeprom takes.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <simavr/avr_eeprom.h>
#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

#include "harness_io.h"

#define F_CPU_HZ 16000000ULL
#define MCUSR_ADDR 0x54 /* MCUSR's data address on the ATmega328P (I/O 0x34) */
#define EXTRF_BIT 1
#define PORF_BIT 0
#define EEPROM_SIZE 1024

static avr_t *avr;
static int master = -1;
static volatile sig_atomic_t stopping;
static uint8_t rxq[65536];
static size_t rx_head, rx_tail; /* bytes from the pty not yet taken by the UART */
static int xoff;                /* the UART's input fifo is full */
static uint64_t resets_open, bytes_in, bytes_out, app_cycles;
static uint32_t boot_base;

static void on_signal(int sig) { (void)sig; stopping = 1; }

static void quiet_logger(avr_t *a, const int level, const char *format, va_list ap)
{
    (void)a;
    if (level <= LOG_ERROR) {
        fputs("legnet-uno: simavr: ", stderr);
        vfprintf(stderr, format, ap);
    }
}

static void uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uint8_t c = (uint8_t)value;
    bytes_out++;
    if (write(master, &c, 1) < 0) { /* nobody has the port open: the byte is lost, as on the board */
    }
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xoff = 0; }
static void uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) { (void)irq; (void)value; (void)param; xoff = 1; }

/* Intel HEX (record types 00 data, 01 end, 02/04 extended addresses, 03/05 start addresses: ignored; simavr 1.6's
 * reader refuses 03, which Optiboot's file has) into mem; returns the lowest address written, UINT32_MAX on error */
static uint32_t load_ihex(const char *path, uint8_t *mem, uint32_t size)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return UINT32_MAX;
    char line[600];
    uint32_t base = 0, low = UINT32_MAX;
    int done = 0;
    while (!done && fgets(line, sizeof line, f)) {
        if (line[0] != ':')
            continue;
        uint8_t rec[256 + 5];
        unsigned n = 0, v;
        for (const char *p = line + 1; n < sizeof rec && sscanf(p, "%2x", &v) == 1; p += 2)
            rec[n++] = (uint8_t)v;
        if (n < 5 || n != 5u + rec[0])
            break;
        uint8_t sum = 0;
        for (unsigned i = 0; i < n; i++)
            sum = (uint8_t)(sum + rec[i]);
        if (sum)
            break;
        uint32_t addr = base + ((uint32_t)rec[1] << 8 | rec[2]);
        if (rec[3] == 0) {
            if (addr + rec[0] > size)
                break;
            memcpy(mem + addr, rec + 4, rec[0]);
            if (rec[0] && addr < low)
                low = addr;
        } else if (rec[3] == 1)
            done = 1;
        else if (rec[3] == 2 && rec[0] == 2)
            base = ((uint32_t)rec[4] << 8 | rec[5]) << 4;
        else if (rec[3] == 4 && rec[0] == 2)
            base = ((uint32_t)rec[4] << 8 | rec[5]) << 16;
    }
    fclose(f);
    return done ? low : UINT32_MAX;
}

static void external_reset(void)
{
    avr_reset(avr);
    avr->pc = boot_base;
    avr->data[MCUSR_ADDR] |= 1 << EXTRF_BIT;
    resets_open++;
}

int main(int argc, char **argv)
{
    const char *boot = NULL, *elf = NULL, *ee_out = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--bootloader") && i + 1 < argc)
            boot = argv[++i];
        else if (!strcmp(argv[i], "--eeprom-out") && i + 1 < argc)
            ee_out = argv[++i];
        else if (argv[i][0] != '-' && !elf)
            elf = argv[i];
        else {
            fprintf(stderr, "usage: legnet-uno --bootloader FILE.hex [--eeprom-out FILE] [APP.elf]\n");
            return 2;
        }
    }
    if (!boot) {
        fprintf(stderr, "usage: legnet-uno --bootloader FILE.hex [--eeprom-out FILE] [APP.elf]\n");
        return 2;
    }
    avr_global_logger_set(quiet_logger);
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr)
        return 2;
    avr_init(avr);
    avr->log = 0;
    if (elf) {
        static elf_firmware_t fw;
        if (elf_read_firmware(elf, &fw) != 0) {
            fprintf(stderr, "legnet-uno: %s: not an AVR ELF\n", elf);
            return 2;
        }
        avr_load_firmware(avr, &fw);
    }
    boot_base = load_ihex(boot, avr->flash, avr->flashend + 1);
    if (boot_base == UINT32_MAX) {
        fprintf(stderr, "legnet-uno: %s: not an Intel HEX file within the flash\n", boot);
        return 2;
    }
    avr->frequency = (uint32_t)F_CPU_HZ;
    avr->avcc = avr->aref = avr->vcc = 5000;
    avr->codeend = avr->flashend; /* code may be written anywhere (the bootloader programs it) */
    avr->reset_pc = boot_base;    /* BOOTRST: every reset enters the boot section */
    avr->pc = boot_base;
    avr->data[MCUSR_ADDR] = 1 << PORF_BIT; /* power-on */
    avr->sleep = no_sleep;
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff, NULL);

    master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
        fprintf(stderr, "legnet-uno: no pty: %s\n", strerror(errno));
        return 2;
    }
    /* opened and closed once: a pty master reports the hang-up (no slave open) only after a first open */
    int peer = open(ptsname(master), O_RDWR | O_NOCTTY);
    if (peer >= 0)
        close(peer);
    struct termios tio;
    if (tcgetattr(master, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(master, TCSANOW, &tio);
    }
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    printf("pty %s\n", ptsname(master));
    fflush(stdout);

    int64_t t0 = mono_ns();
    int open = 0; /* the pty's slave side is open (no hang-up on the master) */
    struct pollfd pfd[2] = {{.fd = master, .events = POLLIN}, {.fd = 0, .events = POLLIN}};
    int rc = 0;
    while (!stopping) {
        uint64_t target = (uint64_t)((mono_ns() - t0) * (F_CPU_HZ / 1000000ULL) / 1000);
        if (avr->cycle < target) {
            avr_cycle_timer_register(avr, target - avr->cycle, stop_here, NULL);
            while (avr->cycle < target && !stopping) {
                uint64_t before = avr->cycle;
                int state = avr_run(avr);
                if (avr->pc < boot_base)
                    app_cycles += avr->cycle - before;
                while (rx_tail != rx_head && !xoff) { /* hand the UART what it can take */
                    avr_raise_irq(uart_in, rxq[rx_tail % sizeof rxq]);
                    rx_tail++;
                    bytes_in++;
                }
                if (state == cpu_Crashed) {
                    fprintf(stderr, "legnet-uno: the MCU crashed at pc 0x%04x\n", (unsigned)avr->pc);
                    rc = 3;
                    stopping = 1;
                }
            }
        }
        if (poll(pfd, 2, 1) < 0 && errno != EINTR)
            break;
        int now_open = !(pfd[0].revents & POLLHUP);
        if (now_open && !open)
            external_reset(); /* the port was opened: DTR asserted, the board resets (see above) */
        open = now_open;
        if (pfd[0].revents & POLLIN) {
            uint8_t buf[4096];
            ssize_t k = read(master, buf, sizeof buf);
            for (ssize_t i = 0; i < k && rx_head - rx_tail < sizeof rxq; i++)
                rxq[rx_head++ % sizeof rxq] = buf[i];
        }
        if (pfd[1].revents & (POLLIN | POLLHUP)) {
            uint8_t buf[64];
            ssize_t k = read(0, buf, sizeof buf);
            if (k <= 0)
                break; /* stdin closed: stop */
            for (ssize_t i = 0; i < k; i++)
                if (buf[i] == 'C') { /* how far the emulation has run, and where */
                    printf("cycles %" PRIu64 " pc 0x%04x\n", (uint64_t)avr->cycle, (unsigned)avr->pc);
                    fflush(stdout);
                }
        }
        if (!open)
            usleep(1000); /* a hung-up master polls as ready at once */
    }
    uint8_t ee[EEPROM_SIZE];
    avr_eeprom_desc_t d = {.ee = ee, .offset = 0, .size = EEPROM_SIZE};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d);
    if (ee_out) {
        FILE *f = fopen(ee_out, "w");
        if (!f) {
            fprintf(stderr, "legnet-uno: --eeprom-out %s: %s\n", ee_out, strerror(errno));
            return 2;
        }
        for (int i = 0; i < EEPROM_SIZE; i++)
            fprintf(f, "%02x", ee[i]);
        fputc('\n', f);
        fclose(f);
    }
    printf("{\"open_resets\":%" PRIu64 ",\"cycles\":%" PRIu64 ",\"app_cycles\":%" PRIu64 ",\"pc\":%u,\"in_app\":%s"
           ",\"bytes_in\":%" PRIu64 ",\"bytes_out\":%" PRIu64 ",\"ubrr0\":%u,\"mcusr\":%u}\n",
           resets_open, (uint64_t)avr->cycle, app_cycles, (unsigned)avr->pc, avr->pc < boot_base ? "true" : "false",
           bytes_in, bytes_out, (unsigned)(avr->data[0xC4] | avr->data[0xC5] << 8), (unsigned)avr->data[MCUSR_ADDR]);
    return rc;
}
