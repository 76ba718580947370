# The simavr board (build/sim/board_avr) and the Mega image it runs.
# Included by sim/Makefile, which sets REPO, OUT, DEVICES and COMMON.
#   make -C sim avr          build/sim/board_avr and, if missing or stale, the Mega ELF
#   make -C sim avr-board    only build/sim/board_avr
#   make -C sim avr-bench    10 simulated seconds of the Mega image: the multiple of real time
# Needs Debian's libsimavr-dev (simavr 1.6) and, for the ELF, the offline PlatformIO build.
AVRB_OBJ := $(OUT)/obj/avr
AVRB_CC ?= gcc
AVRB_CFLAGS := -O2 -std=gnu11 -Wall -Wextra -Werror -I$(REPO)/sim -I$(REPO)/sim/devices
AVRB_LIBS := -lsimavr

# The Mega image at PlatformIO's standard path for the offline env.
AVR_FW_ENV := offline_megaatmega2560
AVR_FW_ELF := $(REPO)/.pio/build/$(AVR_FW_ENV)/firmware.elf
AVR_FW_SRCS := $(REPO)/platformio.ini $(wildcard $(REPO)/firmware/src/* $(REPO)/firmware/include/* \
	$(REPO)/firmware/lib/*/src/* $(REPO)/platforms/avr/*.json $(REPO)/platforms/avr/boards/* \
	$(REPO)/platforms/avr/builder/*)

AVRB_OBJS := $(AVRB_OBJ)/board_avr.o $(patsubst $(REPO)/sim/%.c,$(AVRB_OBJ)/%.o,$(COMMON))

$(AVRB_OBJ)/%.o: $(REPO)/sim/%.c
	@mkdir -p $(dir $@)
	$(AVRB_CC) $(AVRB_CFLAGS) -MMD -MP -c $< -o $@

$(OUT)/board_avr: $(AVRB_OBJS)
	$(AVRB_CC) $^ $(AVRB_LIBS) -o $@

# Rebuilt when a firmware source is newer than the ELF. PLATFORMIO_BUILD_DIR is cleared so
# that the ELF lands where this rule (and tests/sim) look for it.
$(AVR_FW_ELF): $(AVR_FW_SRCS)
	@echo "Building the Mega image: python3 tools/pio_offline.py run -e $(AVR_FW_ENV)"
	cd $(REPO) && env -u PLATFORMIO_BUILD_DIR python3 tools/pio_offline.py run -e $(AVR_FW_ENV)
	@touch $@

.PHONY: avr-board avr-firmware avr-bench
avr: $(OUT)/board_avr $(AVR_FW_ELF)
avr-board: $(OUT)/board_avr
avr-firmware: $(AVR_FW_ELF)

avr-bench: $(OUT)/board_avr $(AVR_FW_ELF)
	$(OUT)/board_avr $(AVR_FW_ELF) --bench 10

-include $(wildcard $(AVRB_OBJ)/*.d $(AVRB_OBJ)/*/*.d)
