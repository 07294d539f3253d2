# tcawrist firmware: ATmega2560 (Arduino Mega2560) with avr-libc, no Arduino core.
#
#   make all     build/tcawrist.elf + build/tcawrist.hex, print avr-size
#   make test    build the portable code with the host gcc and run the unit test
#                against ../tests/vectors/protocol_vectors.json (ASan/UBSan if available)
#   make sim     build the simavr harness build/tcasim (needs libsimavr-dev)
#   make flash   avrdude -c wiring -P $(PORT) (stk500v2 bootloader)
#   make clean

MCU      ?= atmega2560
F_CPU    ?= 16000000UL
PORT     ?= /dev/ttyACM0
BUILD    ?= build
CC_AVR   ?= avr-gcc
OBJCOPY  ?= avr-objcopy
SIZE     ?= avr-size
HOSTCC   ?= gcc

WARN      = -Wall -Wextra -Werror
AVRFLAGS  = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -std=gnu11 -Os $(WARN) -ffunction-sections \
            -fdata-sections -fshort-enums $(CFLAGS_EXTRA)
AVRLDFLAGS = -mmcu=$(MCU) -Wl,--gc-sections

PORTABLE  = src/crc.c src/proto.c src/n100.c src/therm.c
FW_SRC    = src/main.c $(PORTABLE)
FW_HDR    = $(wildcard src/*.h)
VECTORS   = ../tests/vectors/protocol_vectors.json

SAN := $(shell echo 'int main(void){return 0;}' | $(HOSTCC) -x c - -fsanitize=address,undefined \
         -o /dev/null >/dev/null 2>&1 && echo -fsanitize=address,undefined -fno-sanitize-recover=all)
HOSTFLAGS = -std=c11 -O1 -g $(WARN) -pedantic $(SAN)

.PHONY: all test sim flash clean size

all: $(BUILD)/tcawrist.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/tcawrist.elf: $(FW_SRC) $(FW_HDR) Makefile | $(BUILD)
	$(CC_AVR) $(AVRFLAGS) $(AVRLDFLAGS) $(FW_SRC) -o $@

$(BUILD)/tcawrist.hex: $(BUILD)/tcawrist.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(BUILD)/tcawrist.elf
	$(SIZE) $<
	-$(SIZE) -C --mcu=$(MCU) $< 2>/dev/null || true

HOST_TEST = test/test_host.c test/json_mini.c test/n100_ref.c

$(BUILD)/test_host: $(HOST_TEST) test/json_mini.h test/n100_ref.h $(PORTABLE) $(FW_HDR) \
                    Makefile | $(BUILD)
	$(HOSTCC) $(HOSTFLAGS) $(HOST_TEST) $(PORTABLE) -o $@ -lm

test: $(BUILD)/test_host
	$(BUILD)/test_host $(VECTORS)

$(BUILD)/tcasim: sim/tcasim.c Makefile | $(BUILD)
	$(HOSTCC) -std=gnu99 -O2 $(WARN) -I/usr/include/simavr sim/tcasim.c -o $@ -lsimavr

sim: $(BUILD)/tcasim $(BUILD)/tcawrist.elf

flash: $(BUILD)/tcawrist.hex
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
