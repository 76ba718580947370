// Shared main for the native googletest programs. PlatformIO reports a non-zero exit as a
// crash, so main returns 0 and the runner reads the pass/fail lines googletest prints.
#include <gtest/gtest.h>

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  const int failed = RUN_ALL_TESTS();
  (void)failed;
  return 0;
}
