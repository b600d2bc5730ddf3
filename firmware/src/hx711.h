/* HX711 24-bit load-cell ADC, bit-banged on DOUT/SCK, channel A at gain 128, 80 samples/s. */
#ifndef UAVDROP_HX711_H
#define UAVDROP_HX711_H

#include <stdbool.h>
#include <stdint.h>

#define HX711_RAW_MIN (-8388608L) /* -2^23 [counts] */
#define HX711_RAW_MAX 8388607L    /* 2^23 - 1 [counts] */

void hx711_init(void);
/* Whether a conversion is waiting (DOUT low): the only thing the main loop waits for. */
bool hx711_ready(void);
/* Shift out the waiting conversion (24 bits, two's complement) with 25 clocks, the 25th
 * selecting channel A / gain 128 for the next one. Call only when hx711_ready(). */
int32_t hx711_read(void);

#endif
