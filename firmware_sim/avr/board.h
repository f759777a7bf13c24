/* board.h: facts about the leg board the reference firmware runs on (an ATmega328P at 16 MHz), shared by the
 * firmware, its unit tests and the bench harness. legnet/boards/avr.py reads the LG_BOARD_* numbers it needs from
 * this file (one source for both sides). */
#ifndef LEGNET_BOARD_H
#define LEGNET_BOARD_H

#ifndef F_CPU
#define F_CPU 16000000UL /* crystal; a ceramic resonator (0.5 %) is also within SPEC 5.5 */
#endif

#define LG_FIRMWARE_ID 0x4c41u /* FIRMWARE_ID register: 'L' 'A', the AVR reference firmware (the Python model is 0x4c01) */

/* USART: UBRR = F_CPU / (16 * baud) - 1 = 19 with U2X0 = 0: exactly 50000 baud, 0.0 % error (background.md#avr) */
#define LG_UBRR (F_CPU / (16UL * LEGNET_BAUD) - 1)
#define LG_BAUD_ACTUAL (F_CPU / (16UL * (LG_UBRR + 1)))

/* Analog front end (the bridge amplifier in front of ADC0, AVcc = AREF = 5.000 V): zero strain reads code 512, and
 * at ADC_GAIN 1.0 one 6-bit count is 8 ADC codes, i.e. 24 microstrain per count as in firmware_sim/adc.py
 * (full_scale_ue 1536 over 64 counts): code = 512 + strain_ue / 3. */
#define LG_BOARD_AVCC_MV 5000
#define LG_BOARD_ADC_ZERO_CODE 512
#define LG_BOARD_ADC_CODES_PER_COUNT 8
#define LG_BOARD_UE_PER_COUNT 24
#define LG_ADC_MAX_CODE 1023

/* EEPROM layout (bytes). The factory writes the identity block; the host's calibration lands in CAL_n and CALIBRATED. */
#define LG_EE_MAGIC0 0x00 /* 'L' */
#define LG_EE_MAGIC1 0x01 /* 'N' */
#define LG_EE_ADDRESS 0x02
#define LG_EE_CALIBRATED 0x03
#define LG_EE_FACTORY_OFFSET 0x04 /* 16-bit LE, signed Q12.4 counts */
#define LG_EE_NETWORK_ID 0x06     /* 16-bit LE, 0..4095 (SPEC 4.5); never sent */
#define LG_EE_CAL 0x10            /* CAL_0..CAL_15, 16-bit LE each */
#define LG_EE_SIZE 0x30

/* Timing of this firmware's interrupt paths, in CPU cycles: from the USART's receive-complete flag to the TCNT1 read
 * in USART_RX_vect (interrupt response and jump 7, register saves 38, the read 1: avr-objdump of the build); how
 * early the slot timer's interrupt is asked for, before the key-up time (its entry takes about 30; another interrupt
 * it may have to wait for, EE_READY_vect writing the next EEPROM byte or TIMER1_OVF_vect, about 60 more: the key
 * then still rises at least 12 us before the start bit, measured in the emulator: 13.5 us worst, 16.9 us usually);
 * from the spin loop seeing the start time to the UDR0 write (19: measured in the emulator as the mean reply offset
 * with 0 here). Re-measure after changing the interrupt handlers (benchmarks/bench_avr.py). */
#define LG_RX_ENTRY_CYCLES 46
#define LG_TX_ENTRY_CYCLES 128
#define LG_TX_WRITE_CYCLES 19

/* The transmitter key: PD4 drives the radio's TX enable (high = carrier on). Not PD2/PD3: those are INT0/INT1, and
 * simavr polls a low-level external interrupt pin every cycle, which would keep the emulated core from sleeping. */
#define LG_KEY_PORT PORTD
#define LG_KEY_DDR DDRD
#define LG_KEY_BIT PD4

/* The receive-complete flag rises when the stop bit is sampled, half a bit before the stop bit ends (SPEC 5.2). */
#define LG_RXC_BEFORE_STOP_END_CYCLES (F_CPU / LEGNET_BAUD / 2)

/* Deliberate defects, to test the testers (compile with -DLG_FAULT_...; the Makefile's FAULT= variable):
 *   LG_FAULT_LATE_US=N     every sample reply N us late (SPEC 5.4)
 *   LG_FAULT_WRONG_SLOT    every sample reply one slot later than its SLOT register says (SPEC 7.5 catches it)
 *   LG_FAULT_IGNORE_COMMANDS  management requests are never acted on or answered (SPEC 6.7) */
#ifndef LG_FAULT_LATE_US
#define LG_FAULT_LATE_US 0
#endif

#endif
