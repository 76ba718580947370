// The shared googletest main for this program's test files.
#include "../gtest_main.inc"
