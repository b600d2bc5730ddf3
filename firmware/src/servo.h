/* Gripper servo: Timer1 fast PWM at 50 Hz on OC1A (Arduino D9), hardware-timed pulses. */
#ifndef UAVDROP_SERVO_H
#define UAVDROP_SERVO_H

#include <stdbool.h>

/* Start the 50 Hz pulse train with the gripper closed. */
void servo_init(void);
/* Command the pulse width for open (release) or closed; takes effect at the next period. */
void servo_set_open(bool open);

#endif
