#include "servo.h"

#include <avr/io.h>

#include "config.h"

#define TICKS_PER_US 2                /* clk / 8 at 16 MHz */
#define PERIOD_TICKS 40000u           /* 20 ms */

static void set_pulse_us(uint16_t us) { OCR1A = (uint16_t)(us * TICKS_PER_US - 1); }

void servo_init(void)
{
    set_pulse_us(SERVO_CLOSED_US);
    ICR1 = PERIOD_TICKS - 1;
    DDRB |= _BV(PB1);
    /* mode 14: fast PWM, TOP = ICR1; OC1A set at BOTTOM, cleared on compare match.
     * OCR1A is double-buffered, so a change never produces a runt pulse. */
    TCCR1A = _BV(COM1A1) | _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);
}

void servo_set_open(bool open) { set_pulse_us(open ? SERVO_OPEN_US : SERVO_CLOSED_US); }
