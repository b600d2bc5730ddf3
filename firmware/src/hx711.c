#include "hx711.h"

#include "config.h"

#include <avr/io.h>
#include <util/atomic.h>
#include <util/delay.h>

#define PULSES_GAIN_128 25

void hx711_init(void)
{
    HX711_DDR |= _BV(HX711_SCK) | _BV(HX711_RATE);
    HX711_DDR &= (uint8_t)~_BV(HX711_DOUT);
    HX711_PORT &= (uint8_t)~_BV(HX711_SCK);
    HX711_PORT |= _BV(HX711_RATE) | _BV(HX711_DOUT); /* 80 Hz; pull-up on the open line */
}

bool hx711_ready(void) { return !(HX711_PIN & _BV(HX711_DOUT)); }

int32_t hx711_read(void)
{
    uint32_t value = 0;
    for (uint8_t i = 0; i < PULSES_GAIN_128; ++i) {
        /* An interrupt inside the high phase could stretch it past the 60 us that powers
         * the HX711 down; the low phase may last as long as it likes. */
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            HX711_PORT |= _BV(HX711_SCK);
            _delay_us(1); /* DOUT settles 0.1 us after the rising edge */
            value = (value << 1) | ((HX711_PIN >> HX711_DOUT) & 1u);
            HX711_PORT &= (uint8_t)~_BV(HX711_SCK);
        }
        _delay_us(1);
    }
    value >>= 1; /* the 25th clock shifted in DOUT's idle high, not data */
    if (value & 0x800000UL)
        value |= 0xFF000000UL; /* sign-extend the 24-bit reading */
    return (int32_t)value;
}
