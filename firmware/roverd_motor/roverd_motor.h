// Constants of the roverd motor firmware: version, protocol limits and timeouts.
#ifndef ROVERD_MOTOR_H
#define ROVERD_MOTOR_H

#define ROVERD_MOTOR_VERSION "1.0.0"   // reported by `?`; the host checks the major number
#define ROVERD_BAUD 115200UL           // USART0, 8N1
#define ROVERD_LINE_MAX 32             // longest accepted line without the newline
#define ROVERD_SPEED_MAX 255           // |left|, |right| <= 255 (full PWM duty)
#define ROVERD_LINK_TIMEOUT_US 500000UL // link watchdog: no valid line for 500 ms -> stop
#define ROVERD_ESTOP_BYTE '!'          // out-of-band emergency stop, anywhere in the stream

#endif
