# Offline stand-in for PlatformIO's `atmelavr` platform, using Debian's gcc-avr/binutils-avr.
# Produces firmware.elf and firmware.hex; PlatformIO's own `checkprogsize` then prints the
# flash and RAM lines against the board's upload.maximum_size / maximum_ram_size.
import sys

from SCons.Script import AlwaysBuild, Builder, Default, DefaultEnvironment

env = DefaultEnvironment()

env.Replace(
    AR="avr-gcc-ar",  # the LTO-aware wrappers, as the stock platform uses
    RANLIB="avr-gcc-ranlib",
    AS="avr-gcc",
    CC="avr-gcc",
    CXX="avr-g++",
    OBJCOPY="avr-objcopy",
    SIZETOOL="avr-size",
    ARFLAGS=["rc"],
    SIZECHECKCMD="$SIZETOOL -A -d $SOURCES",
    SIZEPROGREGEXP=r"^(?:\.text|\.data|\.bootloader)\s+(\d+).*",
    SIZEDATAREGEXP=r"^(?:\.data|\.bss|\.noinit)\s+(\d+).*",
    PROGNAME="firmware",
    PROGSUFFIX=".elf",
)
env.Append(
    ASFLAGS=["-x", "assembler-with-cpp", "-flto", "-mmcu=$BOARD_MCU"],
    CCFLAGS=["-Os", "-ffunction-sections", "-fdata-sections", "-flto", "-mmcu=$BOARD_MCU"],
    CFLAGS=["-std=gnu11", "-fno-fat-lto-objects"],
    CPPDEFINES=[("F_CPU", "$BOARD_F_CPU")],
    LINKFLAGS=["-Os", "-mmcu=$BOARD_MCU", "-Wl,--gc-sections", "-flto", "-fuse-linker-plugin"],
    LIBS=["m"],
    BUILDERS=dict(
        ElfToHex=Builder(
            action=env.VerboseAction("$OBJCOPY -O ihex -R .eeprom $SOURCES $TARGET", "Building $TARGET"),
            suffix=".hex",
        )
    ),
)

elf = env.BuildProgram()
hexfile = env.ElfToHex("$BUILD_DIR/${PROGNAME}", elf)
AlwaysBuild(env.Alias("size", elf, env.VerboseAction("$SIZETOOL -A -d $SOURCES", "Calculating size $SOURCE")))


def _no_upload(target, source, env):
    pioenv = env.subst("$PIOENV")
    stock = pioenv.removeprefix("offline_")
    sys.stderr.write(f"Error: {pioenv} only builds (no upload tool offline); use `pio run -e {stock} -t upload`\n")
    return 1


AlwaysBuild(env.Alias("upload", hexfile, _no_upload))
Default([hexfile])
