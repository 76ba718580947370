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
COMMON := $(REPO)/sim/board_protocol.c $(REPO)/sim/eeprom_file.c $(DEVICES)

# The dependency files (-MMD) name absolute paths of the checkout that wrote them, so objects
# built by another checkout (a copied or moved tree, or an OUT two checkouts share) would be
# judged against that checkout's headers and a changed header here would not rebuild them.
# The obj folder records which checkout and OUT built it, and starts over when another does.
CHECKOUT_STAMP := $(OUT)/obj/checkout
CHECKOUT_ID := $(REPO) $(abspath $(OUT))
ifneq ($(shell cat '$(CHECKOUT_STAMP)' 2>/dev/null),$(CHECKOUT_ID))
$(shell rm -rf '$(OUT)/obj' && mkdir -p '$(OUT)/obj' && echo '$(CHECKOUT_ID)' > '$(CHECKOUT_STAMP)')
endif

.PHONY: all native avr clean
all: native avr

include native.mk
include avr.mk

clean:
	rm -rf $(OUT)
