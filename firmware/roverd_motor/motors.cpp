// Motor outputs: direction pin LOW = forward, PWM duty = |speed| (analogWrite).
#include <Arduino.h>
#include <util/atomic.h>

#include "motors.h"
#include "pins.h"
#include "uart.h"

static volatile int16_t current_left;
static volatile int16_t current_right;

static void set_side(uint8_t pwm_pin, uint8_t dir_pin, int16_t speed) {
    // analogWrite(pin, 0) and (pin, 255) switch the pin to a plain digital output.
    digitalWrite(dir_pin, speed < 0 ? HIGH : LOW);
    analogWrite(pwm_pin, speed < 0 ? -speed : speed);
}

void motors_begin(void) {
    digitalWrite(PIN_LEFT_PWM, LOW);
    digitalWrite(PIN_RIGHT_PWM, LOW);
    digitalWrite(PIN_LEFT_DIR, LOW);
    digitalWrite(PIN_RIGHT_DIR, LOW);
    pinMode(PIN_LEFT_PWM, OUTPUT);
    pinMode(PIN_RIGHT_PWM, OUTPUT);
    pinMode(PIN_LEFT_DIR, OUTPUT);
    pinMode(PIN_RIGHT_DIR, OUTPUT);
    current_left = 0;
    current_right = 0;
}

bool motors_set(int16_t left, int16_t right) {
    bool applied = false;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (!uart_estop_pending()) {
            // Zero the PWM first so a change of direction never drives the old duty backwards.
            if ((left < 0) != (current_left < 0)) {
                digitalWrite(PIN_LEFT_PWM, LOW);
            }
            if ((right < 0) != (current_right < 0)) {
                digitalWrite(PIN_RIGHT_PWM, LOW);
            }
            set_side(PIN_LEFT_PWM, PIN_LEFT_DIR, left);
            set_side(PIN_RIGHT_PWM, PIN_RIGHT_DIR, right);
            current_left = left;
            current_right = right;
            applied = true;
        }
    }
    return applied;
}

void motors_off_from_isr(void) {
    digitalWrite(PIN_LEFT_PWM, LOW);
    digitalWrite(PIN_RIGHT_PWM, LOW);
    current_left = 0;
    current_right = 0;
}

bool motors_moving(void) {
    bool moving;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        moving = current_left != 0 || current_right != 0;
    }
    return moving;
}
