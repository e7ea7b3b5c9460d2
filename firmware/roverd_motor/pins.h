// Pin map of the motor board (Arduino Uno, ATmega328P, 16 MHz) for a Rover 5 chassis.
// The default is the common 2-channel shield layout: one PWM pin and one direction pin per side.
// Both PWM pins must be analogWrite-capable; D5 and D6 are Timer0's OC0B and OC0A.
#ifndef ROVERD_PINS_H
#define ROVERD_PINS_H

#define PIN_LEFT_PWM 5   // D5 (PD5, OC0B): left track speed, duty = |left|
#define PIN_LEFT_DIR 4   // D4 (PD4): left track direction, LOW = forward, HIGH = reverse
#define PIN_RIGHT_PWM 6  // D6 (PD6, OC0A): right track speed, duty = |right|
#define PIN_RIGHT_DIR 7  // D7 (PD7): right track direction, LOW = forward, HIGH = reverse

#endif
