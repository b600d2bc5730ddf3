/* The board's behaviour (docs/arduino-protocol.md): tension lines, status, commands, the
 * heartbeat fail-safe. Hardware is reached through the other modules; time is passed in. */
#ifndef UAVDROP_BOARD_H
#define UAVDROP_BOARD_H

#include <stdbool.h>
#include <stdint.h>

/* Start: gripper closed, fail-safe active, settings from EEPROM; sends B and S. cause is the
 * protocol's reset-cause letter. */
void board_start(char cause, uint32_t now_ms);
/* Send one HX711 reading as a calibrated T line (dropped, leaving a sequence gap, when the
 * UART buffer is full). */
void board_sample(int32_t raw);
/* Everything else due at now_ms: received lines, EEPROM writes, fail-safe, status. */
void board_poll(uint32_t now_ms);
/* Whether board_poll() has work that should not wait for the next clock tick. */
bool board_busy(void);

#endif
