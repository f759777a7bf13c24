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

/* EEPROM: one record, kept twice (copies at LG_EE_COPY_A and LG_EE_COPY_B), offsets within a record in bytes. The
 * factory (or `legnet provision`) writes the identity; the host's calibration lands in CAL_n and CALIBRATED. A copy is
 * valid if its magic, layout version and CRC check; of two valid copies the one with the later write count (SEQ, mod
 * 256) is used. A change is written whole, with SEQ + 1 and its CRC last, into the other copy: a power cut while it is
 * written leaves that copy invalid and the unit on the old values, or the new copy complete. No valid copy: the unit
 * is unprovisioned and transmits nothing (it is not slave 0). */
#define LG_EE_COPY_A 0x00
#define LG_EE_COPY_B 0x40
#define LG_EE_MAGIC0 0x00 /* 'L' */
#define LG_EE_MAGIC1 0x01 /* 'N' */
#define LG_EE_ADDRESS 0x02
#define LG_EE_CALIBRATED 0x03
#define LG_EE_FACTORY_OFFSET 0x04 /* 16-bit LE, signed Q12.4 counts */
#define LG_EE_NETWORK_ID 0x06     /* 16-bit LE, 0..4095 (SPEC 4.5); never sent */
#define LG_EE_VERSION 0x08        /* the record's layout version: LG_EE_LAYOUT */
#define LG_EE_SEQ 0x09            /* write count mod 256 */
#define LG_EE_STAMP 0x0a          /* 16-bit LE: the CRC of the flash identity record this record came from (0xffff: none) */
#define LG_EE_CAL 0x10            /* CAL_0..CAL_15, 16-bit LE each */
#define LG_EE_CRC 0x30            /* CRC-16/XMODEM (polynomial 0x1021, from 0) of bytes 0x00..0x2f, little-endian */
#define LG_EE_SIZE 0x32           /* one record */
#define LG_EE_LAYOUT 2
#define LG_UNPROVISIONED 0xff     /* lg_persist.address of a unit with no valid record */
/* The flash identity record: the same record in the last 128-byte page of the application flash, below the Uno's
 * 512-byte boot section (0x7e00), where `legnet flash --provision` writes it through the bootloader (Optiboot writes
 * flash only, not EEPROM). A valid one whose CRC is not the EEPROM record's STAMP is taken into the EEPROM at boot
 * (written as any change is, into the other copy), once: calibration written later over management stays. The
 * firmware must end below it (make check's flash budget, 16 KB, keeps it far below). */
#define LG_PROVISION_FLASH 0x7d80

/* Timing of this firmware's interrupt paths, in CPU cycles: from the USART's receive-complete flag to the TCNT1 read
 * in USART_RX_vect (interrupt response and jump 7, register saves 38, the read 1: avr-objdump of the build); how
 * early the slot timer's interrupt is asked for, before the UBRR0L write one bit ahead of the start bit (its entry
 * takes about 30; another interrupt it may have to wait for, EE_READY_vect writing the next EEPROM byte or
 * TIMER1_OVF_vect, about 60 more); from the spin loop seeing the restart time to the UBRR0L write (measured in the
 * emulator as the mean reply offset with 0 here); from the spin loop seeing the key's arm time to the prescaler reset
 * that times the key-up (measured as the key lead's shortfall with 0 here: 12.25-12.81 us, not 14; with it
 * 13.94-14.50). The key rises LG_KEY_MARGIN_TICKS more than LEGNET_TX_KEYUP_NS before the start bit (the spin loop
 * sees its time up to 1 us late: 2 us keep the lead at 12 us or more) and drops (the key's one-shot, below) as much
 * after the last stop bit. Re-measure after changing the interrupt handlers
 * (benchmarks/bench_avr.py). */
#define LG_RX_ENTRY_CYCLES 46
#define LG_TX_ENTRY_CYCLES 128
#define LG_TX_UBRR_CYCLES 21
#define LG_TX_SHOT_CYCLES 24
#define LG_KEY_MARGIN_TICKS 32
#define LG_STACK_PAINT 0xa5 /* free RAM is filled with this at reset: the stack's high-water mark shows in it */
#define LG_BIT_TICKS (F_CPU / LEGNET_BAUD) /* one bit: UBRR0 + 1 prescaler ticks of 16 cycles (U2X0 = 0) */

/* The transmitter key: PD5 drives the radio's TX enable (high = carrier on), as OC0B, Timer0's compare output B, in a
 * one-shot: Timer0 in fast PWM with TOP = OCR0A = 0 (mode 7) and OC0B set at its compare match, cleared at BOTTOM
 * (COM0B = 3), at clk/64 (4 us ticks). Idle, the counter sits at 0 (TOP), OC0B low. The firmware arms a key-up by
 * resetting the prescaler (GTCCR.PSRSYNC; Timer1 runs unprescaled, so it is untouched) and writing TCNT0 =
 * LG_SHOT_OCR - LG_SHOT_ARM_TICKS, above TOP: the counter counts up to 0xff (ATmega328P datasheet, Timer0: a TOP
 * below TCNT0 lets it count to MAX and wrap), sets OC0B at OCR0B (LG_SHOT_ARM_TICKS ticks on: the key-up) and clears
 * it at the wrap to 0 (LG_SHOT_TICKS after that: the key-down), where it stays; nothing the firmware does or fails to
 * do after the write holds the key longer. The pulse is the key lead, one reply frame and the tail: 216 us, under the
 * 230 us slot. Not PD2/PD3: those are INT0/INT1, and simavr polls a low-level external interrupt pin every cycle,
 * which would keep the emulated core from sleeping. simavr 1.6 does not model a counter above TOP (its OC0B never
 * moves in this mode), so the bench harness models the one-shot from the TCNT0 write (legnet_avr_board.c). */
#define LG_KEY_PORT PORTD
#define LG_KEY_DDR DDRD
#define LG_KEY_BIT PD5
#define LG_SHOT_PRESCALE 64 /* Timer0 at clk/64 */
#define LG_SHOT_TICKS ((LG_TICKS(LEGNET_TX_KEYUP_NS) + 2 * LG_KEY_MARGIN_TICKS + LEGNET_REPLY_SYMBOLS * LG_TICKS(LEGNET_CHAR_NS)) / LG_SHOT_PRESCALE)
#define LG_SHOT_OCR (256 - LG_SHOT_TICKS) /* OCR0B: the key is up from OCR0B to 0xff */
#define LG_SHOT_ARM_TICKS 3 /* the key rises this many ticks after the arming write (not 1: a TCNT0 write blocks a match on the next tick) */

/* The receive-complete flag rises at the stop bit's vote: the receiver finds a start bit at the first of its 16 samples
 * per bit (one per UBRR0 + 1 cycles) that sees the line low, and takes each bit by majority of its samples 8, 9 and 10
 * (ATmega328P datasheet, USART0 "Asynchronous Data Reception"): RXC rises 9 bits and 10 samples after the sample that
 * saw the start bit, 0 to 1 sample after its falling edge: 6 to 7 samples before the stop bit's end (the sampling
 * instant, SPEC 5.2), 6.5 taken (within +-0.6 us). */
#define LG_RXC_BEFORE_STOP_END_CYCLES (F_CPU / LEGNET_BAUD * 6 / 16 + F_CPU / LEGNET_BAUD / 32)

/* Deliberate defects, to test the testers (compile with -DLG_FAULT_...; the Makefile's FAULT= variable):
 *   LG_FAULT_LATE_US=N     every sample reply N us late (SPEC 5.4)
 *   LG_FAULT_WRONG_SLOT    every sample reply one slot later than its SLOT register says (SPEC 7.5 catches it)
 *   LG_FAULT_IGNORE_COMMANDS  management requests are never acted on or answered (SPEC 6.7)
 *   LG_FAULT_MGMT_CRC      the management CRC-12 starts from 0, not the network id (SPEC 6.5; seen at network id != 0)
 *   LG_FAULT_NO_FOREIGN_CHECK  a locked slave takes any sync about a cycle on as its master's (SPEC 5.9)
 *   LG_FAULT_NO_DRIFT_TRACKING slots timed by the slave's own oscillator alone, not the master's period (SPEC 5.5)
 *   LG_FAULT_NO_BITCLOCK_RESTART  UDR0 written at the slot time: the start bit waits for the bit clock (SPEC 5.4)
 *   LG_FAULT_KEY_LATE      the transmitter keyed up 4 us before the start bit, not 12 (SPEC 5.3)
 *   LG_FAULT_STALE_SAMPLE  each reply carries the conversion of the sync before (SPEC 5.2)
 *   LG_FAULT_HANG_ONCE     the receive interrupt hangs, key up, after 200 replies: the key's one-shot must drop it within
 *                          a slot, the watchdog must recover the unit */
#ifndef LG_FAULT_LATE_US
#define LG_FAULT_LATE_US 0
#endif

#endif
