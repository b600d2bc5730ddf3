/* uavdrop load-cell and gripper firmware for the Arduino Uno (ATmega328P, 16 MHz), bare
 * avr-libc. Protocol: docs/arduino-protocol.md. Wiring: config.h.
 *
 * One main loop, woken from idle sleep by every interrupt (the 1 kHz clock tick, UART bytes):
 * it reads the HX711 when its ready line is low, handles received lines, runs the fail-safe
 * and the status heartbeat, and kicks the watchdog. Nothing in it waits. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "board.h"
#include "clock.h"
#include "hx711.h"
#include "servo.h"
#include "uart.h"

/* Reset cause: MCUSR, or, when a bootloader cleared it, the copy Optiboot (>= 6) leaves in r2.
 * Captured before the C runtime, which also disables the watchdog: after a watchdog reset it
 * stays enabled at its shortest timeout and would reset the board again during start-up. */
static uint8_t reset_flags __attribute__((section(".noinit")));

void capture_reset_cause(void) __attribute__((naked, used, section(".init3")));
void capture_reset_cause(void)
{
    uint8_t from_bootloader;
    __asm__ __volatile__("mov %0, r2" : "=r"(from_bootloader));
    reset_flags = MCUSR ? MCUSR : from_bootloader;
    MCUSR = 0;
    wdt_disable();
}

static char reset_cause(uint8_t flags)
{
    if (flags & _BV(PORF)) return 'P';
    if (flags & _BV(BORF)) return 'B';
    if (flags & _BV(WDRF)) return 'W';
    if (flags & _BV(EXTRF)) return 'E';
    return 'U';
}

int main(void)
{
    clock_init();
    uart_init();
    servo_init();
    hx711_init();
    set_sleep_mode(SLEEP_MODE_IDLE); /* timers and the UART keep running */
    sei();
    board_start(reset_cause(reset_flags), clock_ms());
    wdt_enable(WDTO_250MS);
    for (;;) {
        wdt_reset();
        if (hx711_ready())
            board_sample(hx711_read());
        board_poll(clock_ms());
        cli();
        if (!board_busy() && !hx711_ready()) {
            sleep_enable();
            sei(); /* the instruction after sei runs first: no wake-up is lost */
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
