/* The settings kept in EEPROM: load-cell calibration and fail-safe timeout, in one record
 * with a version byte and a CRC-8; factory defaults while no valid record is stored.
 *
 * Writing is non-blocking: an EEPROM byte takes 3.4 ms to program, so the record is written
 * one byte per main-loop pass (only the bytes that change) and then read back. */
#ifndef UAVDROP_SETTINGS_H
#define UAVDROP_SETTINGS_H

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    int32_t offset;       /* calibration zero [counts] */
    int32_t scale_nn;     /* calibration slope, non-zero [nN/count] */
    uint16_t failsafe_ms; /* heartbeat fail-safe timeout [ms] */
} settings_t;

typedef enum {
    STORE_IDLE,   /* no write in progress */
    STORE_BUSY,   /* bytes still being programmed */
    STORE_DONE,   /* the record was written and reads back equal (reported once) */
    STORE_FAILED, /* the read-back differs (reported once) */
} store_state_t;

/* The stored settings, or the factory defaults; returns whether a valid record was found. */
bool settings_load(settings_t *s);
/* Begin writing s; the caller polls settings_store_poll() until DONE or FAILED. */
void settings_store_start(const settings_t *s);
/* Program the next changed byte when the EEPROM is ready; never waits. */
store_state_t settings_store_poll(void);

#endif
