#include "clock.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "config.h"

static volatile uint32_t ticks_ms;

ISR(TIMER0_COMPA_vect) { ++ticks_ms; }

void clock_init(void)
{
    TCCR0A = _BV(WGM01);                        /* CTC, TOP = OCR0A */
    OCR0A = (uint8_t)(F_CPU / 64 / 1000 - 1);   /* 16 MHz / 64 / 250 = 1 kHz */
    TIMSK0 = _BV(OCIE0A);
    TCCR0B = _BV(CS01) | _BV(CS00);             /* clk / 64 */
}

uint32_t clock_ms(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ticks_ms; }
    return t;
}
