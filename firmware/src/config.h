/* Board wiring and build-time settings of the uavdrop load-cell / gripper firmware.
 *
 * Arduino Uno (ATmega328P, 16 MHz). Every value can be overridden with -D at build time.
 */
#ifndef UAVDROP_CONFIG_H
#define UAVDROP_CONFIG_H

#ifndef F_CPU
#define F_CPU 16000000UL
#endif

/* HX711 load-cell amplifier, all on port D. */
#define HX711_DDR DDRD
#define HX711_PORT PORTD
#define HX711_PIN PIND
#define HX711_DOUT PD2 /* Arduino D2: data out, low when a conversion is ready */
#define HX711_SCK PD3  /* Arduino D3: serial clock (held high > 60 us powers the chip down) */
#define HX711_RATE PD4 /* Arduino D4: driven high = 80 samples/s (low would be 10) */

/* Gripper servo on OC1A, Arduino D9 (PB1), 50 Hz. */
#ifndef SERVO_CLOSED_US
#define SERVO_CLOSED_US 1000 /* pulse width holding the gripper closed [us] */
#endif
#ifndef SERVO_OPEN_US
#define SERVO_OPEN_US 2000 /* pulse width opening the gripper (release) [us] */
#endif

#define UART_BAUD 115200UL

/* Factory settings, used while the EEPROM holds no valid record. */
#define DEFAULT_OFFSET 8000L     /* calibration zero [counts] */
#define DEFAULT_SCALE_NN 25000L  /* calibration slope, a 5 kg cell at gain 128 [nN/count] */
#define DEFAULT_FAILSAFE_MS 1000 /* heartbeat fail-safe timeout [ms] */

#define STATUS_PERIOD_MS 500 /* status line period (2 Hz) [ms] */

#endif
