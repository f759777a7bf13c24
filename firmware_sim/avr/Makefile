# The AVR reference slave firmware, its unit tests (host gcc and the emulator) and the emulated bench board.
#   make                      firmware ELF, host tests, AVR tests, bench harness (in $(BUILD), default build/avr at the top)
#   make FAULT=late           a firmware with a planted defect: $(FAULTS) below (board.h)
#   make size                 flash and RAM use (avr-size)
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
CORE = slave_core.c slave_core.h board.h legnet_protocol.h

all: firmware host-tests avr-tests harness
firmware: $(FIRMWARE)
host-tests: $(BUILD)/test_core $(BUILD)/core_sim
avr-tests: $(BUILD)/test_core.elf
harness: $(BUILD)/legnet-avr-board

$(BUILD):
	mkdir -p $(BUILD)

$(FIRMWARE): main_avr.c $(CORE) | $(BUILD)
	@test -z "$(FAULT)" -o -n "$(FAULT_$(FAULT))" || { echo "unknown FAULT=$(FAULT): $(FAULTS)"; exit 2; }
	$(AVR_CC) $(AVR_CFLAGS) $(FAULT_$(FAULT)) $(AVR_LDFLAGS) -o $@ main_avr.c slave_core.c

$(BUILD)/test_core.elf: tests/test_core.c $(CORE) | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -I. -o $@ tests/test_core.c slave_core.c

$(BUILD)/test_core: tests/test_core.c $(CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/test_core.c slave_core.c

$(BUILD)/core_sim: tests/core_sim.c $(CORE) | $(BUILD)
	$(CC) $(HOST_CFLAGS) -I. -o $@ tests/core_sim.c slave_core.c

$(BUILD)/legnet-avr-board: harness/legnet_avr_board.c | $(BUILD)
	$(CC) $(HARNESS_CFLAGS) -o $@ harness/legnet_avr_board.c $(HARNESS_LIBS)

size: $(FIRMWARE)
	$(AVR_SIZE) -C --mcu=$(MCU) $(FIRMWARE)

clean:
	rm -rf $(BUILD)

.PHONY: all firmware host-tests avr-tests harness size clean
