// roverd-sim: run the motor firmware ELF in simavr, bridge UART0 to a pty, report the motors.
//
//   roverd-sim FIRMWARE.elf [--link PATH] [--speed X] [--mcu NAME] [--freq HZ]
//
// stdout, one event per line, time stamps in nanoseconds of simulated time:
//   ready <pty> <freq> <mcu>      the pty to open (and PATH, a symlink to it, if given)
//   motor <t> <left> <right>      signed track duty -255..255 (sign from the direction pin)
//   rx <t> <hex>                  a host byte started on the wire into the board
//   out <t> <text>                a line the firmware sent (at its newline)
//   reset <t>                     the core restarted (hardware watchdog)
//   time <t>                      every 50 ms, so a reader always knows the simulated time
//   exit <reason>
//
// Why not simavr's uart_pty part: it creates /tmp/simavr-uart0 (parallel runs clash) and
// turns a closed pty into a stream of garbage; here one thread bridges the pty, paces the
// host bytes at the line rate, and throttles simulated time to wall time (--speed 0: free run).
// The harness keeps the pty slave open itself so the host may close and reopen it.
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_io.h"
#include "sim_irq.h"

// Default motor pin map (firmware/roverd_motor/pins.h) on the ATmega328P:
// D5 = PD5 = OC0B left PWM, D4 = PD4 left direction, D6 = PD6 = OC0A right PWM, D7 = PD7.
#define REG_DDRD 0x2A
#define REG_PORTD 0x2B
#define REG_TCCR0A 0x44
#define REG_OCR0A 0x47
#define REG_OCR0B 0x48
#define BIT_COM0A1 7
#define BIT_COM0B1 5
#define LEFT_PWM_BIT 5
#define LEFT_DIR_BIT 4
#define RIGHT_PWM_BIT 6
#define RIGHT_DIR_BIT 7

// Host bytes are fed at 100 us each: a little slower than simavr's own 93.5 us byte time at
// UBRR 16 / U2X (11 bit word), so its receive fifo never queues and each byte's arrival time
// is its `rx` stamp plus one byte time.
#define RX_BYTE_NS 100000ULL
#define SLICE_NS 250000ULL // run this much simulated time between pty services
#define TIME_NS 50000000ULL // period of the `time` lines
#define QUEUE 4096

static volatile sig_atomic_t stopping;
static void on_signal(int sig) {
    (void)sig;
    stopping = 1;
}

static uint8_t rx_queue[QUEUE];
static size_t rx_len, rx_pos;
static uint8_t tx_queue[QUEUE];
static size_t tx_len;
static char out_line[256];
static size_t out_len;
static avr_t *avr;

static uint64_t wall_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ULL + (uint64_t)ts.tv_nsec;
}

static uint64_t sim_ns(void) {
    return (uint64_t)((__uint128_t)avr->cycle * 1000000000ULL / avr->frequency);
}

static avr_cycle_count_t avr_nsec_to_cycles(uint64_t ns) {
    return (avr_cycle_count_t)((__uint128_t)ns * avr->frequency / 1000000000ULL);
}

static void uart_output_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    uint8_t byte = (uint8_t)value;
    if (tx_len < QUEUE) {
        tx_queue[tx_len++] = byte;
    }
    if (byte == '\n') {
        out_line[out_len] = '\0';
        printf("out %llu %s\n", (unsigned long long)sim_ns(), out_line);
        out_len = 0;
    } else if (out_len < sizeof(out_line) - 1) {
        out_line[out_len++] = (byte >= 32 && byte < 127) ? (char)byte : '?';
    }
}

static int side_duty(uint8_t pwm_bit, uint8_t dir_bit, uint8_t com_bit, uint16_t ocr) {
    uint8_t ddr = avr->data[REG_DDRD];
    uint8_t port = avr->data[REG_PORTD];
    if (!(ddr & (1 << pwm_bit))) {
        return 0; // an input pin drives nothing
    }
    int duty;
    if (avr->data[REG_TCCR0A] & (1 << com_bit)) {
        duty = avr->data[ocr];
    } else {
        duty = (port & (1 << pwm_bit)) ? 255 : 0; // analogWrite 0/255 -> digital pin
    }
    int reverse = (ddr & (1 << dir_bit)) && (port & (1 << dir_bit));
    return reverse ? -duty : duty;
}

// simavr's own messages go to stderr so stdout carries only the events above.
static void log_to_stderr(struct avr_t *core, const int level, const char *format, va_list ap) {
    if (!core || level <= core->log) {
        vfprintf(stderr, format, ap);
    }
}

static int die(const char *what) {
    printf("exit %s: %s\n", what, strerror(errno));
    return 2;
}

int main(int argc, char **argv) {
    const char *elf = NULL, *link = NULL, *mcu = "atmega328p";
    double speed = 1.0;
    uint32_t freq = 16000000;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--link") && i + 1 < argc) {
            link = argv[++i];
        } else if (!strcmp(argv[i], "--speed") && i + 1 < argc) {
            speed = atof(argv[++i]);
        } else if (!strcmp(argv[i], "--mcu") && i + 1 < argc) {
            mcu = argv[++i];
        } else if (!strcmp(argv[i], "--freq") && i + 1 < argc) {
            freq = (uint32_t)strtoul(argv[++i], NULL, 10);
        } else if (argv[i][0] != '-' && !elf) {
            elf = argv[i];
        } else {
            fprintf(stderr, "usage: %s FIRMWARE.elf [--link PATH] [--speed X] [--mcu NAME] [--freq HZ]\n",
                    argv[0]);
            return 2;
        }
    }
    if (!elf) {
        fprintf(stderr, "roverd-sim: no firmware ELF given\n");
        return 2;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    avr_global_logger_set(log_to_stderr);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);

    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof(firmware));
    if (elf_read_firmware(elf, &firmware) != 0) {
        printf("exit cannot read %s\n", elf);
        return 2;
    }
    if (firmware.mmcu[0]) {
        mcu = firmware.mmcu;
    }
    // simavr would otherwise run at 1 MHz and millis() would be 16 times slow.
    if (!firmware.frequency) {
        firmware.frequency = freq;
    }
    avr = avr_make_mcu_by_name(mcu);
    if (!avr) {
        printf("exit unknown mcu %s\n", mcu);
        return 2;
    }
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &firmware);
    avr->frequency = firmware.frequency;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_t *uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_t *uart_out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    avr_irq_register_notify(uart_out, uart_output_hook, NULL);

    int master, slave;
    char slave_name[256];
    if (openpty(&master, &slave, slave_name, NULL, NULL) < 0) {
        return die("openpty");
    }
    struct termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    if (link) {
        char tmp[4096];
        snprintf(tmp, sizeof(tmp), "%s.%d", link, (int)getpid());
        unlink(tmp);
        if (symlink(slave_name, tmp) != 0 || rename(tmp, link) != 0) {
            return die("symlink");
        }
    }
    printf("ready %s %u %s\n", slave_name, avr->frequency, mcu);

    uint64_t start = wall_ns();
    const avr_cycle_count_t slice_cycles = avr_nsec_to_cycles(SLICE_NS);
    const avr_cycle_count_t rx_cycles = avr_nsec_to_cycles(RX_BYTE_NS);
    avr_cycle_count_t next_rx = 0;
    uint64_t next_time = TIME_NS;
    uint8_t seen[5] = {0xff, 0xff, 0xff, 0xff, 0xff};
    int last_left = 0x7fff, last_right = 0x7fff;
    int state = cpu_Running;
    const char *reason = "stopped";
    while (!stopping) {
        avr_cycle_count_t slice_end = avr->cycle + slice_cycles;
        while (avr->cycle < slice_end) {
            if (rx_pos < rx_len && avr->cycle >= next_rx) {
                uint8_t byte = rx_queue[rx_pos++];
                printf("rx %llu %02x\n", (unsigned long long)sim_ns(), byte);
                avr_raise_irq(uart_in, byte);
                next_rx = avr->cycle + rx_cycles;
            }
            avr_flashaddr_t pc_before = avr->pc;
            state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) {
                break;
            }
            if (avr->pc == 0 && pc_before != 0) {
                printf("reset %llu\n", (unsigned long long)sim_ns());
            }
            // Cheap test first: the motor outputs depend on these five registers only.
            const uint8_t *d = avr->data;
            if (d[REG_DDRD] != seen[0] || d[REG_PORTD] != seen[1] || d[REG_TCCR0A] != seen[2] ||
                d[REG_OCR0A] != seen[3] || d[REG_OCR0B] != seen[4]) {
                seen[0] = d[REG_DDRD];
                seen[1] = d[REG_PORTD];
                seen[2] = d[REG_TCCR0A];
                seen[3] = d[REG_OCR0A];
                seen[4] = d[REG_OCR0B];
                int left = side_duty(LEFT_PWM_BIT, LEFT_DIR_BIT, BIT_COM0B1, REG_OCR0B);
                int right = side_duty(RIGHT_PWM_BIT, RIGHT_DIR_BIT, BIT_COM0A1, REG_OCR0A);
                if (left != last_left || right != last_right) {
                    printf("motor %llu %d %d\n", (unsigned long long)sim_ns(), left, right);
                    last_left = left;
                    last_right = right;
                }
            }
        }
        if (state == cpu_Done || state == cpu_Crashed) {
            reason = state == cpu_Done ? "firmware finished" : "firmware crashed";
            break;
        }
        if (sim_ns() >= next_time) {
            printf("time %llu\n", (unsigned long long)sim_ns());
            next_time += TIME_NS;
        }
        if (rx_pos == rx_len) {
            rx_pos = rx_len = 0;
        }
        if (rx_len < QUEUE) {
            ssize_t got = read(master, rx_queue + rx_len, QUEUE - rx_len);
            if (got > 0) {
                rx_len += (size_t)got;
            }
        }
        if (tx_len > 0) {
            ssize_t put = write(master, tx_queue, tx_len);
            if (put > 0) {
                memmove(tx_queue, tx_queue + put, tx_len - (size_t)put);
                tx_len -= (size_t)put;
            } else if (put < 0 && errno == EAGAIN) {
                tx_len = 0; // nobody reads the pty: drop, as a wire would
            }
        }
        if (speed > 0) {
            uint64_t sim = sim_ns();
            uint64_t wall = (uint64_t)((double)(wall_ns() - start) * speed);
            if (sim > wall) {
                uint64_t ahead = (uint64_t)((double)(sim - wall) / speed);
                struct pollfd pfd = {master, POLLIN, 0};
                struct timespec ts = {(time_t)(ahead / 1000000000ULL), (long)(ahead % 1000000000ULL)};
                ppoll(&pfd, 1, &ts, NULL);
            }
        }
    }
    printf("exit %s\n", reason);
    if (link) {
        unlink(link);
    }
    close(slave);
    close(master);
    return 0;
}
