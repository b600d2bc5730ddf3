#include "settings.h"

#include <avr/eeprom.h>
#include <stddef.h>
#include <string.h>
#include <util/crc16.h>

#include "config.h"
#include "hx711.h"

#define RECORD_ADDR ((uint8_t *)0)
#define RECORD_VERSION 1

typedef struct {
    uint8_t version;
    settings_t s;
    uint8_t crc; /* CRC-8 (poly 0x07) of the bytes before it */
} __attribute__((packed)) record_t;

static record_t pending;
static uint8_t next_byte; /* index of the next byte of `pending` to program */
static bool busy;

static uint8_t record_crc(const record_t *r)
{
    const uint8_t *p = (const uint8_t *)r;
    uint8_t crc = 0;
    for (uint8_t i = 0; i < offsetof(record_t, crc); ++i)
        crc = _crc8_ccitt_update(crc, p[i]);
    return crc;
}

static bool valid(const record_t *r)
{
    return r->version == RECORD_VERSION && r->crc == record_crc(r) && r->s.scale_nn != 0
        && r->s.offset >= HX711_RAW_MIN && r->s.offset <= HX711_RAW_MAX
        && r->s.failsafe_ms >= 100 && r->s.failsafe_ms <= 60000;
}

bool settings_load(settings_t *s)
{
    record_t r;
    eeprom_read_block(&r, RECORD_ADDR, sizeof r);
    if (valid(&r)) {
        *s = r.s;
        return true;
    }
    s->offset = DEFAULT_OFFSET;
    s->scale_nn = DEFAULT_SCALE_NN;
    s->failsafe_ms = DEFAULT_FAILSAFE_MS;
    return false;
}

void settings_store_start(const settings_t *s)
{
    pending.version = RECORD_VERSION;
    pending.s = *s;
    pending.crc = record_crc(&pending);
    next_byte = 0;
    busy = true;
}

store_state_t settings_store_poll(void)
{
    if (!busy)
        return STORE_IDLE;
    if (!eeprom_is_ready())
        return STORE_BUSY;
    const uint8_t *src = (const uint8_t *)&pending;
    /* skip the bytes already equal; program at most one, which returns without waiting */
    while (next_byte < sizeof pending) {
        uint8_t i = next_byte++;
        if (eeprom_read_byte(RECORD_ADDR + i) != src[i]) {
            eeprom_write_byte(RECORD_ADDR + i, src[i]);
            return STORE_BUSY;
        }
    }
    busy = false;
    record_t back;
    eeprom_read_block(&back, RECORD_ADDR, sizeof back);
    return memcmp(&back, &pending, sizeof back) == 0 ? STORE_DONE : STORE_FAILED;
}
