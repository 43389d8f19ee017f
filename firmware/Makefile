# The reference motor-controller firmware: a portable core (core/), a hardware layer per
# target (hal/avr, hal/hosted), the simulated robot (model/) and the simavr harness (sim/).
#
#   make avr      the ATmega328P build: build/avr/zf-firmware.elf and .hex, and its budget
#   make hosted   the core on Linux with a simulated robot behind a pty: build/hosted/zf-firmware
#   make test     the core's unit tests, under the address and undefined-behaviour sanitizers
#   make sim      the simavr harness that runs the AVR build: build/sim/zf-avr-sim
#   make flash PORT=/dev/ttyACM0   write the AVR build with avrdude (an Uno's bootloader)
#   make BOARD=name ...            another board header, board/name.h (default uno_tb6612)

BOARD ?= uno_tb6612
BUILD ?= build
CORE := $(wildcard core/*.c)
MODEL := $(wildcard model/*.c)
AVR_HAL := $(wildcard hal/avr/*.c)
HOSTED_HAL := $(wildcard hal/hosted/*.c)
SIM := $(wildcard sim/*.c)
TESTS := $(wildcard tests/*.c)
HEADERS := $(wildcard core/*.h hal/*.h hal/*/*.h model/*.h board/*.h sim/*.h)
INCLUDES := -Icore -Ihal -Imodel -Iboard -DBOARD_HEADER='"$(BOARD).h"'

CC ?= cc
HOST_FLAGS := -std=c99 -O2 -g -Wall -Wextra -Werror -Wshadow -Wconversion -D_DEFAULT_SOURCE
SANITIZE := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer

AVR_CC := avr-gcc
AVR_MCU := atmega328p
AVR_FLAGS := -std=c99 -Os -g -Wall -Wextra -Werror -mmcu=$(AVR_MCU) -DF_CPU=16000000UL \
	-ffunction-sections -fdata-sections -DFW_AVR

.PHONY: all avr hosted test sim flash clean
all: hosted test

avr: $(BUILD)/avr/zf-firmware.hex
	@avr-size --mcu=$(AVR_MCU) -C $(BUILD)/avr/zf-firmware.elf

$(BUILD)/avr/zf-firmware.elf: $(CORE) $(AVR_HAL) $(HEADERS)
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_FLAGS) $(INCLUDES) -o $@ $(CORE) $(AVR_HAL) -Wl,--gc-sections -lm

$(BUILD)/avr/zf-firmware.hex: $(BUILD)/avr/zf-firmware.elf
	avr-objcopy -O ihex -R .eeprom $< $@

hosted: $(BUILD)/hosted/zf-firmware

$(BUILD)/hosted/zf-firmware: $(CORE) $(HOSTED_HAL) $(MODEL) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_FLAGS) $(SANITIZE) $(INCLUDES) -DFW_HOSTED -o $@ $(CORE) $(HOSTED_HAL) $(MODEL) -lm -lutil

test: $(BUILD)/hosted/test_core
	$(BUILD)/hosted/test_core

$(BUILD)/hosted/test_core: $(CORE) $(TESTS) $(MODEL) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(HOST_FLAGS) $(SANITIZE) $(INCLUDES) -DFW_UNIT_TEST -Itests -o $@ $(CORE) $(TESTS) $(MODEL) -lm

sim: $(BUILD)/sim/zf-avr-sim

$(BUILD)/sim/zf-avr-sim: $(SIM) $(MODEL) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) -std=gnu99 -O2 -g -Wall -Wextra -Werror -D_DEFAULT_SOURCE $(INCLUDES) -I/usr/include/simavr \
		-o $@ $(SIM) $(MODEL) -lsimavr -lm -lutil -lpthread

flash: $(BUILD)/avr/zf-firmware.hex
	avrdude -p $(AVR_MCU) -c arduino -P $(PORT) -b 115200 -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
