# Build the simavr harness that runs the motor firmware for the tests (Debian packages
# libsimavr-dev, libsimavrparts1, libelf-dev, pkg-config).
#   make                -> ../roverd_motor/build/harness/roverd-sim (gitignored)
#   make BUILD=/tmp/h   -> /tmp/h/roverd-sim
BUILD ?= ../roverd_motor/build/harness
CC ?= cc
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

$(BUILD)/roverd-sim: roverd_sim.c
	@mkdir -p $(BUILD)
	$(CC) -O2 -Wall -Wextra -std=gnu11 $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS) -lelf -lutil

.PHONY: clean
clean:
	rm -rf $(BUILD)
