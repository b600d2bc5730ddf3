/* Millisecond clock from Timer0 (CTC, 1 kHz interrupt). The tick also wakes the main loop
 * from idle sleep, which bounds how late it notices the HX711's ready line. */
#ifndef UAVDROP_CLOCK_H
#define UAVDROP_CLOCK_H

#include <stdint.h>

void clock_init(void);
/* Milliseconds since start; wraps after 49 days, so compare with unsigned differences. */
uint32_t clock_ms(void);

#endif
