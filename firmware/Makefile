# uavdrop firmware (ATmega328P, 16 MHz, bare avr-libc) and its simavr test harness.
# `make` builds build/uavdrop.elf, build/uavdrop.hex and build/harness; scripts/build-firmware
# is the entry point that also prints the sizes.

MCU := atmega328p
F_CPU := 16000000UL
BUILD := build

AVR_CC := avr-gcc
AVR_OBJCOPY := avr-objcopy
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -flto
AVR_LDFLAGS := -mmcu=$(MCU) -Os -flto -Wl,--gc-sections

SRC := $(wildcard src/*.c)
HDR := $(wildcard src/*.h)

CC ?= cc
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) -lelf -lm
HARNESS_CFLAGS := -O2 -std=gnu11 -Wall -Wextra -Werror -Wno-unused-parameter

.PHONY: all firmware harness clean
all: firmware harness
firmware: $(BUILD)/uavdrop.hex
harness: $(BUILD)/harness

$(BUILD)/uavdrop.elf: $(SRC) $(HDR) Makefile
	@mkdir -p $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(SRC)

$(BUILD)/uavdrop.hex: $(BUILD)/uavdrop.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/harness: sim/harness.c Makefile
	@mkdir -p $(BUILD)
	$(CC) $(HARNESS_CFLAGS) $(SIMAVR_CFLAGS) -o $@ $< $(SIMAVR_LIBS) -lutil

clean:
	rm -rf $(BUILD)
