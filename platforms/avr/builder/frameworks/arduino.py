# Arduino framework for the offline AVR platform: the core, variant and bundled libraries
# (Wire, SPI, EEPROM, ...) come from Debian's arduino-core-avr.
import os
import sys

from SCons.Script import DefaultEnvironment

env = DefaultEnvironment()
board = env.BoardConfig()

ARDUINO_AVR_DIR = "/usr/share/arduino/hardware/arduino/avr"
if not os.path.isdir(ARDUINO_AVR_DIR):
    sys.stderr.write(f"Error: {ARDUINO_AVR_DIR} is missing; run tools/setup.sh (apt arduino-core-avr)\n")
    env.Exit(1)

core_dir = os.path.join(ARDUINO_AVR_DIR, "cores", board.get("build.core"))
variant_dir = os.path.join(ARDUINO_AVR_DIR, "variants", board.get("build.variant"))

env.Append(
    CPPDEFINES=[
        ("ARDUINO", 10808),  # the IDE version stock PlatformIO announces
        "ARDUINO_" + board.get("build.board"),
        "ARDUINO_ARCH_AVR",
        ("DECIMAL_DIG", "__DECIMAL_DIG__"),  # avr-gcc 5.4's C++ <float.h> lacks it; WString.cpp needs it
    ],
    CXXFLAGS=["-std=gnu++11", "-fpermissive", "-fno-exceptions", "-fno-threadsafe-statics"],
    CPPPATH=[core_dir, variant_dir],
    LIBSOURCE_DIRS=[os.path.join(ARDUINO_AVR_DIR, "libraries")],
)
# The core is Debian's, not ours: build it quietly (as the Arduino IDE does, -w) so that the
# project's -Wall -Wextra output stays about the project.
core_env = env.Clone()
core_env.Append(CCFLAGS=["-w"])
env.Prepend(LIBS=[core_env.BuildLibrary(os.path.join("$BUILD_DIR", "FrameworkArduino"), core_dir)])
