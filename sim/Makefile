# Builds the virtual rig's boards into build/sim/ (see sim/PROTOCOL.md).
#   make -C sim            both boards
#   make -C sim native     build/sim/libboard_native.so (the firmware core on the PC, loaded by
#                          the rig) and build/sim/board_native (the same board as a process)
#   make -C sim avr        build/sim/board_avr: the AVR image under simavr
# The native board's rules are in native.mk, the simavr board's in avr.mk.
REPO := $(abspath ..)
OUT := $(REPO)/build/sim
CORE := $(REPO)/firmware/lib/pneumarc_core/src
DEVICES := $(wildcard $(REPO)/sim/devices/*.c)
COMMON := $(REPO)/sim/board_protocol.c $(DEVICES)

.PHONY: all native avr clean
all: native avr

include native.mk
include avr.mk

clean:
	rm -rf $(OUT)
