// The two track motors: signed speeds -255..255 on a direction pin and a PWM pin per side.
#ifndef ROVERD_MOTORS_H
#define ROVERD_MOTORS_H

#include <stdint.h>

// Drive both pins of each side low and make them outputs (motors stopped).
void motors_begin(void);

// Set both sides atomically. Refused (returns false) while an emergency stop byte has been
// received but not yet taken by the main loop, so a line parsed before the `!` cannot
// restart the motors after it.
bool motors_set(int16_t left, int16_t right);

// Zero both PWM pins at once; called from the UART receive interrupt on `!`.
void motors_off_from_isr(void);

// True when either side has a non-zero speed.
bool motors_moving(void);

#endif
