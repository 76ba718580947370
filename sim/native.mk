# The native board (the Board class, native_board.cpp), as the library the rig loads
# (build/sim/libboard_native.so, from native_board_library.cpp) and as a process
# (build/sim/board_native, main() in native_board_main.cpp), and the virtual rig's tests
# (make -C sim test).
# Included by sim/Makefile, which sets REPO, OUT, CORE, DEVICES and COMMON.
# -pic: the objects go into a shared library too; objects of a checkout built before that
# (without -fPIC, which no .d file records) stay out of it.
NATIVE_OBJ := $(OUT)/obj/native-pic
SIM_CC ?= gcc
SIM_CXX ?= g++
SIM_CFLAGS := -O2 -fPIC -std=c11 -Wall -Wextra -Werror -I$(REPO)/sim -I$(REPO)/sim/devices
SIM_CXXFLAGS := -O2 -fPIC -std=gnu++14 -Wall -Wextra -Werror -I$(REPO)/sim -I$(REPO)/sim/devices -I$(CORE) \
	-I$(REPO)/firmware/include
SIM_DEPFLAGS = -MMD -MP

# The C shared with the simavr board: the protocol and the device models.
COMMON_OBJS := $(patsubst $(REPO)/sim/%.c,$(NATIVE_OBJ)/%.o,$(COMMON))
DEVICE_OBJS := $(patsubst $(REPO)/sim/%.c,$(NATIVE_OBJ)/%.o,$(DEVICES))
# The firmware's portable core, built for the PC (readout_avr.S is the AVR's kernel).
CORE_SRCS := $(wildcard $(CORE)/*.cpp)
CORE_OBJS := $(patsubst $(CORE)/%.cpp,$(NATIVE_OBJ)/core/%.o,$(CORE_SRCS))

$(NATIVE_OBJ)/%.o: $(REPO)/sim/%.c
	@mkdir -p $(dir $@)
	$(SIM_CC) $(SIM_CFLAGS) $(SIM_DEPFLAGS) -c $< -o $@

$(NATIVE_OBJ)/core/%.o: $(CORE)/%.cpp
	@mkdir -p $(dir $@)
	$(SIM_CXX) $(SIM_CXXFLAGS) $(SIM_DEPFLAGS) -c $< -o $@

$(NATIVE_OBJ)/%.o: $(REPO)/sim/%.cpp
	@mkdir -p $(dir $@)
	$(SIM_CXX) $(SIM_CXXFLAGS) $(SIM_DEPFLAGS) -c $< -o $@

BOARD_OBJS := $(NATIVE_OBJ)/native_board.o $(NATIVE_OBJ)/file_nv_store.o $(CORE_OBJS) $(COMMON_OBJS)
native: $(OUT)/board_native $(OUT)/libboard_native.so
$(OUT)/board_native: $(NATIVE_OBJ)/native_board_main.o $(BOARD_OBJS)
	$(SIM_CXX) $^ -o $@
# Only the pneumarc_board_* functions are exported: two boards built from different headers
# can then be loaded side by side without one's firmware symbols binding to the other's.
$(OUT)/libboard_native.so: $(NATIVE_OBJ)/native_board_library.o $(BOARD_OBJS) $(REPO)/sim/native_board_library.map
	$(SIM_CXX) -shared -Wl,--version-script=$(REPO)/sim/native_board_library.map \
		$(NATIVE_OBJ)/native_board_library.o $(BOARD_OBJS) -o $@

# ---- tests of the device models and the EEPROM file (tests/sim/test_devices.cpp, googletest) ----
GTEST_LIBS ?= -lgtest -lgtest_main -pthread
$(NATIVE_OBJ)/test_devices.o: $(REPO)/tests/sim/test_devices.cpp
	@mkdir -p $(dir $@)
	$(SIM_CXX) $(SIM_CXXFLAGS) $(SIM_DEPFLAGS) -c $< -o $@

$(OUT)/test_devices: $(NATIVE_OBJ)/test_devices.o $(DEVICE_OBJS) $(NATIVE_OBJ)/eeprom_file.o $(NATIVE_OBJ)/file_nv_store.o
	$(SIM_CXX) $^ $(GTEST_LIBS) -o $@

.PHONY: test test-devices test-board-native
test: test-devices test-board-native
test-devices: $(OUT)/test_devices
	$(OUT)/test_devices
# The native board through the protocol (the native cases of tests/sim/test_board.py, pytest).
test-board-native: $(OUT)/board_native
	cd $(REPO) && python3 -m pytest -q tests/sim/test_board.py -k native

-include $(wildcard $(NATIVE_OBJ)/*.d $(NATIVE_OBJ)/*/*.d)
