# Offline stand-in for PlatformIO's `native` platform: build with the host's gcc/g++ and, for
# `pio test`, link Debian's libgtest (libgtest-dev) instead of a registry copy of googletest.
from SCons.Script import AlwaysBuild, Default, DefaultEnvironment

env = DefaultEnvironment()
env.Replace(AR="ar", AS="gcc", CC="gcc", CXX="g++", RANLIB="ranlib")

if "test" in env.GetBuildType():
    env.Append(LIBS=["gtest", "pthread"])

program = env.BuildProgram()
AlwaysBuild(env.Alias("exec", program, env.VerboseAction("$SOURCE", "Executing $SOURCE")))
Default([program])
