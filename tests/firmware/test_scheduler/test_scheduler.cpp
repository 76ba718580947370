// The tick grid, lateness, skipped slots and the host-silence watchdog, including the
// 2^32 us wrap of the device clock (every 71.6 min).
#include <gtest/gtest.h>

#include "host_watchdog.h"
#include "tick_scheduler.h"

using pneumarc::HostWatchdog;
using pneumarc::TickScheduler;
using pneumarc::TickStart;

TEST(TickScheduler, OnTimeTicksFollowTheGrid) {
  TickScheduler s;
  s.begin(1000, 10000);
  EXPECT_TRUE(s.due(1000));
  TickStart t = s.start(1000);
  EXPECT_EQ(t.slotUs, 1000u);
  EXPECT_FALSE(s.due(10999));
  EXPECT_TRUE(s.due(11000));
  t = s.start(11050);  // 50 us of jitter: on the grid, not late
  EXPECT_EQ(t.slotUs, 11000u);
  EXPECT_EQ(t.lateUs, 50u);
  EXPECT_FALSE(t.late);
  EXPECT_EQ(s.nextSlotUs(), 21000u);  // jitter does not accumulate
  EXPECT_EQ(s.ticks(), 2u);
  EXPECT_EQ(s.lateTicks(), 0u);
}

TEST(TickScheduler, CountsLateTicksAndSkippedSlots) {
  // Period 10 ms, first slot at 0; the lateness threshold is a quarter period, 2.5 ms.
  TickScheduler s;
  s.begin(0, 10000);
  TickStart t = s.start(2500);  // exactly at the threshold: not late
  EXPECT_EQ(t.slotUs, 0u);
  EXPECT_FALSE(t.late);
  t = s.start(12501);  // 2.501 ms after its slot
  EXPECT_EQ(t.slotUs, 10000u);
  EXPECT_TRUE(t.late);
  // Next slot 20000; starting at 45000 skips slots 20000 and 30000 and runs slot 40000.
  t = s.start(45000);
  EXPECT_EQ(t.slotUs, 40000u);
  EXPECT_EQ(t.missed, 2u);
  EXPECT_TRUE(t.late);  // 5 ms after slot 40000
  EXPECT_EQ(s.missedSlots(), 2u);
  EXPECT_EQ(s.lateTicks(), 2u);
  EXPECT_EQ(s.nextSlotUs(), 50000u);
}

TEST(TickScheduler, CountsOverruns) {
  TickScheduler s;
  s.begin(0, 10000);
  s.countOverrun();
  s.countOverrun();
  EXPECT_EQ(s.overruns(), 2u);
}

TEST(TickScheduler, SurvivesTheClockWrap) {
  TickScheduler s;
  const uint32_t nearWrap = 0xFFFFFFFFu - 4999u;  // 5 ms before the wrap
  s.begin(nearWrap, 10000);
  s.start(nearWrap);
  EXPECT_FALSE(s.due(0xFFFFFFFFu));
  EXPECT_FALSE(s.due(4999));
  EXPECT_TRUE(s.due(5000));  // 10 ms after nearWrap
  const TickStart t = s.start(5000);
  EXPECT_EQ(t.slotUs, 5000u);
  EXPECT_EQ(t.missed, 0u);
}

TEST(HostWatchdog, ExpiresAfterTheTimeoutAndIsFedByFrames) {
  HostWatchdog w(1000);
  w.feed(0);
  EXPECT_FALSE(w.expired(999999));
  EXPECT_TRUE(w.expired(1000000));
  w.feed(1000000);
  EXPECT_FALSE(w.expired(1999999));
  EXPECT_EQ(w.timeoutMs(), 1000);
}

TEST(HostWatchdog, SurvivesTheClockWrap) {
  HostWatchdog w(500);
  w.feed(0xFFFFFFFFu - 100000u);
  EXPECT_FALSE(w.expired(300000));  // 400.001 ms later
  EXPECT_TRUE(w.expired(400000));   // 500.001 ms later
}

#include "../gtest_main.inc"
