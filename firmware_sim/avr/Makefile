# The AVR reference slave firmware, its unit tests (host gcc and the emulator) and the emulated bench board.
#   make                      firmware ELF, host tests, AVR tests, bench harness (in $(BUILD), default build/avr at the top)
#   make FAULT=late           a firmware with a planted defect: $(FAULTS) below (board.h)
#   make size                 flash and RAM use (avr-size)
#   make test                 the unit tests on the host and on the emulated ATmega328P (legnet-avr-board --selftest),
#                             and the master core's unit tests (tests/test_master.c)
#   make master               the master firmware for the ATmega1284P (main_master_avr.c, master_core.c; docs/hil.md)
#   make check                cppcheck clean (the master too, with its flash and RAM budgets: master-check); gcov line coverage of slave_core.c by the unit tests >= COVERAGE_MIN %;
#                             flash, RAM and a static stack bound within their budgets (below)
# Needs gcc-avr avr-libc binutils-avr (the firmware) and gcc libsimavr-dev libelf-dev (the harness); README.md.
# outside the package (the wheel takes what is in it); legnet passes its own BUILD
BUILD ?= ../../build/avr
MCU = atmega328p
F_CPU = 16000000UL
AVR_CC ?= avr-gcc
AVR_SIZE ?= avr-size
CC ?= gcc
WARN = -Wall -Wextra -Werror=implicit-function-declaration
AVR_CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 $(WARN) -ffunction-sections -fdata-sections
AVR_LDFLAGS = -mmcu=$(MCU) -Wl,--gc-sections
HOST_CFLAGS = -DF_CPU=$(F_CPU) -O1 -g -std=gnu11 $(WARN)
HARNESS_CFLAGS = -O2 -std=gnu11 -Wall -Wextra -Wno-unused-parameter $(shell pkg-config --cflags simavr 2>/dev/null)
HARNESS_LIBS = $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) -lelf -lm

LATE_US ?= 40
FAULT_late = -DLG_FAULT_LATE_US=$(LATE_US)
FAULT_wrong-slot = -DLG_FAULT_WRONG_SLOT
FAULT_ignore-commands = -DLG_FAULT_IGNORE_COMMANDS
FAULT_mgmt-crc = -DLG_FAULT_MGMT_CRC
FAULT_no-foreign-check = -DLG_FAULT_NO_FOREIGN_CHECK
FAULT_no-drift-tracking = -DLG_FAULT_NO_DRIFT_TRACKING
FAULT_no-bitclock-restart = -DLG_FAULT_NO_BITCLOCK_RESTART
FAULT_key-late = -DLG_FAULT_KEY_LATE
FAULT_stale-sample = -DLG_FAULT_STALE_SAMPLE
FAULT_hang-once = -DLG_FAULT_HANG_ONCE
FAULTS = late wrong-slot ignore-commands mgmt-crc no-foreign-check no-drift-tracking no-bitclock-restart key-late stale-sample hang-once
FIRMWARE ?= $(BUILD)/legnet-slave$(if $(FAULT),-$(FAULT)).elf
CORE = slave_core.c slave_core.h seq_whitening.h board.h legnet_protocol.h

all: firmware host-tests avr-tests harness master-tests
firmware: $(FIRMWARE)
host-tests: $(BUILD)/test_core $(BUILD)/core_sim
avr-tests: $(BUILD)/test_core.elf
harness: $(BUILD)/legnet-avr-board $(BUILD)/legnet-uno

$(BUILD):
	mkdir -p $(BUILD)

$(FIRMWARE): main_avr.c $(CORE) | $(BUILD)
	@test -z "$(FAULT)" -o -n "$(FAULT_$(FAULT))" || { echo "unknown FAULT=$(FAULT): $(FAULTS)"; exit 2; }
	$(AVR_CC) $(AVR_CFLAGS) $(FAULT_$(FAULT)) $(AVR_LDFLAGS) -o $@ main_avr.c slave_core.c

$(BUILD)/test_core.elf: tests/test_core.c tests/check.h $(CORE) | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -I. -o $@ tests/test_core.c slave_core.c

$(BUILD)/test_core: tests/test_core.c tests/check.h $(CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/test_core.c slave_core.c

$(BUILD)/core_sim: tests/core_sim.c $(CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/core_sim.c slave_core.c

$(BUILD)/legnet-avr-board: harness/legnet_avr_board.c harness/harness_io.h | $(BUILD)
	$(CC) $(HARNESS_CFLAGS) -o $@ harness/legnet_avr_board.c $(HARNESS_LIBS)

$(BUILD)/legnet-uno: harness/legnet_uno.c harness/harness_io.h | $(BUILD)
	$(CC) $(HARNESS_CFLAGS) -o $@ harness/legnet_uno.c $(HARNESS_LIBS)

# The Uno's bootloader for the emulated Uno (legnet-uno), built from the Optiboot 4.4 source Debian's arduino-core-avr
# ships, with the Uno's settings (its Makefile's atmega328 target: 16 MHz, 115200 baud, at 0x7e00, its version word at
# 0x7ffe) but LED_START_FLASHES=0 and -mrelax for -mshort-calls (gone from avr-gcc 5): the package's own
# optiboot_atmega328.hex, rebuilt by Debian with that compiler, has 20 bytes above 0x7fff, past the ATmega328P's flash,
# and with the three start-up LED flashes this compiler's code is 532 bytes, not the 510 the boot section leaves.
OPTIBOOT_SRC ?= /usr/share/arduino/hardware/arduino/avr/bootloaders/optiboot
optiboot: $(BUILD)/optiboot_atmega328.hex
$(BUILD)/optiboot_atmega328.hex: | $(BUILD)
	@test -f $(OPTIBOOT_SRC)/optiboot.c || { echo "no Optiboot source in $(OPTIBOOT_SRC) (apt-get install arduino-core-avr)"; exit 2; }
	$(AVR_CC) -g -Wall -Os -fno-inline-small-functions -fno-split-wide-types -mrelax -mmcu=$(MCU) -DF_CPU=16000000L \
		'-DLED_START_FLASHES=0' '-DBAUD_RATE=115200' -Wl,--section-start=.text=0x7e00 -Wl,--section-start=.version=0x7ffe \
		-Wl,--relax -Wl,--gc-sections -nostartfiles -nostdlib -o $(BUILD)/optiboot_atmega328.elf $(OPTIBOOT_SRC)/optiboot.c
	@$(AVR_SIZE) -A $(BUILD)/optiboot_atmega328.elf | awk '$$1 == ".text" {printf "optiboot: %d B of the 510 below its version word\n", $$2; if ($$2 > 510) exit 1}'
	avr-objcopy -j .text -j .version -O ihex $(BUILD)/optiboot_atmega328.elf $@

# what `make check` and `make master-check` check alike, as recipe lines:
# $(call coverage_check,DIR,TEST,SOURCE,MINIMUM): the unit tests tests/TEST.c built with gcov in $(BUILD)/DIR and run;
# fails unless they execute at least MINIMUM % of SOURCE's lines
define coverage_check
mkdir -p $(BUILD)/$(1)
rm -f $(BUILD)/$(1)/*.gcda
$(CC) -DF_CPU=$(F_CPU) -O0 -g -std=gnu11 $(WARN) --coverage -I. -o $(BUILD)/$(1)/$(2) tests/$(2).c $(3)
cd $(BUILD)/$(1) && ./$(2) > $(2).out; tail -n 1 $(2).out
@gcov -n -o $(BUILD)/$(1) $(BUILD)/$(1)/$(2)-$(basename $(3)).gcda 2>/dev/null | awk -v min=$(4) \
	'/^File .*$(3)/ {f = 1} f && /^Lines executed/ {split($$2, a, "[:%]"); printf "$(3) line coverage: %s%% of %s lines (minimum %s%%)\n", a[2], $$4, min; if (a[2] + 0 < min) exit 1; exit 0} END {if (!f) exit 1}'
endef
# $(call budget_check,ELF,FLASH_BUDGET,RAM_BUDGET,LABEL): fails unless ELF's flash (.text + .data) and RAM (.data + .bss +
# .noinit) are within the budgets; prints them after LABEL
define budget_check
@$(AVR_SIZE) -A $(1) | awk -v fb=$(2) -v rb=$(3) \
	'$$1 == ".text" || $$1 == ".data" {flash += $$2} $$1 == ".data" || $$1 == ".bss" || $$1 == ".noinit" {ram += $$2} \
	END {printf "$(4)flash %d B (budget %d), RAM %d B (budget %d)\n", flash, fb, ram, rb; if (flash > fb || ram > rb) exit 1}'
endef

# the master (SPEC 12): core logic sans hardware, its host tests, the stdin-driven core for the differential test
MASTER_MCU = atmega1284p
MASTER_CORE = master_core.c master_core.h seq_whitening.h legnet_protocol.h
MASTER_FIRMWARE ?= $(BUILD)/legnet-master.elf
master: $(MASTER_FIRMWARE) $(BUILD)/legnet-avr-master
master-tests: $(BUILD)/test_master $(BUILD)/master_sim

$(BUILD)/legnet-avr-master: harness/legnet_avr_master.c harness/harness_io.h | $(BUILD)
	$(CC) $(HARNESS_CFLAGS) -o $@ harness/legnet_avr_master.c $(HARNESS_LIBS)

$(MASTER_FIRMWARE): main_master_avr.c $(MASTER_CORE) | $(BUILD)
	$(AVR_CC) $(subst -mmcu=$(MCU),-mmcu=$(MASTER_MCU),$(AVR_CFLAGS)) -Wl,--gc-sections -o $@ main_master_avr.c master_core.c

# the master's budgets: flash a quarter of the 128 KB, RAM (data + bss + noinit) half of the 16 KB, the rest for the stack
MASTER_FLASH_BUDGET = 32768
MASTER_RAM_BUDGET = 8192
MASTER_COVERAGE_MIN = 90 # the unit tests' line coverage of master_core.c (multi-symbol replies are not reachable at 6 bits)
master-check: $(MASTER_FIRMWARE)
	$(CPPCHECK) master_core.c main_master_avr.c tests/test_master.c tests/master_sim.c harness/legnet_avr_master.c
	@echo "cppcheck (master): clean"
	$(call coverage_check,mcov,test_master,master_core.c,$(MASTER_COVERAGE_MIN))
	$(call budget_check,$(MASTER_FIRMWARE),$(MASTER_FLASH_BUDGET),$(MASTER_RAM_BUDGET),master )

$(BUILD)/test_master: tests/test_master.c tests/check.h $(MASTER_CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/test_master.c master_core.c

$(BUILD)/master_sim: tests/master_sim.c $(MASTER_CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/master_sim.c master_core.c

size: $(FIRMWARE)
	$(AVR_SIZE) -C --mcu=$(MCU) $(FIRMWARE)

# each run prints its last line, "DONE <passed> <failed>", and fails unless <failed> is 0
test: host-tests avr-tests harness master-tests
	$(BUILD)/test_core > $(BUILD)/test_core.out; tail -n 1 $(BUILD)/test_core.out; grep -q '^DONE [0-9]* 0$$' $(BUILD)/test_core.out
	$(BUILD)/test_master > $(BUILD)/test_master.out; tail -n 1 $(BUILD)/test_master.out; grep -q '^DONE [0-9]* 0$$' $(BUILD)/test_master.out
	$(BUILD)/legnet-avr-board --selftest $(BUILD)/test_core.elf > $(BUILD)/test_core_avr.out; tail -n 1 $(BUILD)/test_core_avr.out; grep -q '^DONE [0-9]* 0' $(BUILD)/test_core_avr.out

# Budgets. Flash: half of the 32 KB (the Uno's bootloader keeps the top 512 B). RAM: data + bss + noinit at most 1 KB
# of the 2 KB, the rest for the stack. Stack: a static bound (no recursion, so a call chain holds each function's frame
# at most once): every function's frame (-fstack-usage) plus a return address each, plus EE_READY_vect's entry once more
# (it may be entered again while it runs, and returns at once); RAM + that bound must leave STACK_SLACK bytes of the 2 KB.
FLASH_BUDGET = 16384
RAM_BUDGET = 1024
RAM_SIZE = 2048
STACK_SLACK = 256
COVERAGE_MIN = 95
CPPCHECK = cppcheck --enable=warning,style,performance,portability --std=c11 --error-exitcode=1 --inline-suppr -q \
	-DF_CPU=$(F_CPU) -D__AVR_ATmega328P__ -D__AVR__ -I.

check: $(FIRMWARE) master-check | $(BUILD)
	@command -v cppcheck >/dev/null || { echo "make check needs cppcheck (apt-get install cppcheck)"; exit 2; }
	$(CPPCHECK) slave_core.c main_avr.c tests/test_core.c tests/core_sim.c harness/legnet_avr_board.c harness/legnet_uno.c
	@echo "cppcheck: clean"
	$(call coverage_check,cov,test_core,slave_core.c,$(COVERAGE_MIN))
	$(call budget_check,$(FIRMWARE),$(FLASH_BUDGET),$(RAM_BUDGET),)
	mkdir -p $(BUILD)/su
	cd $(BUILD)/su && $(AVR_CC) $(AVR_CFLAGS) $(FAULT_$(FAULT)) -fstack-usage -I$(CURDIR) -c $(CURDIR)/main_avr.c $(CURDIR)/slave_core.c 2>/dev/null
	@ram=$$($(AVR_SIZE) -A $(FIRMWARE) | awk '$$1 == ".data" || $$1 == ".bss" || $$1 == ".noinit" {r += $$2} END {print r}'); \
	cat $(BUILD)/su/*.su | awk -F'\t' -v ram=$$ram -v size=$(RAM_SIZE) -v slack=$(STACK_SLACK) \
		'{s += $$2; n++} /__vector_22/ {ee = $$2} END {b = s + 2 * n + ee + 2; \
		printf "stack bound %d B (%d functions); RAM + stack %d B of %d, %d B to spare (minimum %d)\n", b, n, ram + b, size, size - ram - b, slack; \
		if (size - ram - b < slack) exit 1}'

clean:
	rm -rf $(BUILD)

.PHONY: all firmware host-tests avr-tests harness optiboot master master-tests master-check size test check clean
