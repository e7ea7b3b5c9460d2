# Build the roverd motor firmware without the Arduino IDE, from the Debian packages
# gcc-avr, avr-libc, binutils-avr and arduino-core-avr.
#
#   make                      -> build/roverd_motor.elf and build/roverd_motor.hex
#   make BUILD=/tmp/fw        -> somewhere else
#   make DEFINES=-DROVERD_FAULT_HOOKS BUILD=/tmp/fw-fault   (test build with the `H` hang command)
#   make flash PORT=/dev/ttyACM0
#
# The Arduino core is compiled once into $(BUILD)/core/core.a (about 2 s).

ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
MCU ?= atmega328p
F_CPU ?= 16000000L
BUILD ?= build
DEFINES ?=
PORT ?= /dev/ttyACM0
PROGRAMMER ?= arduino
UPLOAD_BAUD ?= 115200

CC := avr-gcc
CXX := avr-g++
OBJCOPY := avr-objcopy
SIZE := avr-size
AVRDUDE := avrdude

CORE_DIR := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/standard
CORE_BUILD := $(BUILD)/core

COMMON := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
	-Os -g -Wall -ffunction-sections -fdata-sections -I$(CORE_DIR) -I$(VARIANT_DIR)
CFLAGS := $(COMMON) -std=gnu11
# DECIMAL_DIG: the Debian core's WString.cpp needs it and gcc-avr 5.4 does not define it in C++.
CXXFLAGS := $(COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -DDECIMAL_DIG=__DECIMAL_DIG__
ASFLAGS := $(COMMON) -x assembler-with-cpp
LDFLAGS := -mmcu=$(MCU) -Os -Wl,--gc-sections

CORE_C := $(wildcard $(CORE_DIR)/*.c)
CORE_CPP := $(wildcard $(CORE_DIR)/*.cpp)
CORE_S := $(wildcard $(CORE_DIR)/*.S)
CORE_OBJ := $(patsubst $(CORE_DIR)/%,$(CORE_BUILD)/%.o,$(CORE_C) $(CORE_CPP) $(CORE_S))

SKETCH_CPP := $(wildcard *.cpp)
SKETCH_OBJ := $(BUILD)/roverd_motor.ino.o $(patsubst %,$(BUILD)/%.o,$(SKETCH_CPP))
HEADERS := $(wildcard *.h)

ELF := $(BUILD)/roverd_motor.elf
HEX := $(BUILD)/roverd_motor.hex

.PHONY: all flash size clean
all: $(HEX)

$(CORE_BUILD)/%.c.o: $(CORE_DIR)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@
$(CORE_BUILD)/%.cpp.o: $(CORE_DIR)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -c $< -o $@
$(CORE_BUILD)/%.S.o: $(CORE_DIR)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(ASFLAGS) -c $< -o $@
$(CORE_BUILD)/core.a: $(CORE_OBJ)
	rm -f $@
	avr-ar rcs $@ $^

$(BUILD)/roverd_motor.ino.o: roverd_motor.ino $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -Wextra $(DEFINES) -include Arduino.h -x c++ -c $< -o $@
$(BUILD)/%.cpp.o: %.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -Wextra $(DEFINES) -c $< -o $@

$(ELF): $(SKETCH_OBJ) $(CORE_BUILD)/core.a
	$(CC) $(LDFLAGS) -o $@ $(SKETCH_OBJ) $(CORE_BUILD)/core.a -lm
	$(SIZE) $@

$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(ELF)
	$(SIZE) --mcu=$(MCU) -C $<

flash: $(HEX)
	$(AVRDUDE) -p $(MCU) -c $(PROGRAMMER) -P $(PORT) -b $(UPLOAD_BAUD) -D -U flash:w:$(HEX):i

clean:
	rm -rf $(BUILD)
