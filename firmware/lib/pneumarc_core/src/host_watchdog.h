// Host-silence watchdog: the outputs must go to zero when no valid host frame has arrived
// for `timeoutMs`. Any valid frame (a ping is enough) feeds it.
#pragma once

#include <stdint.h>

#include "clock.h"

namespace pneumarc {

class HostWatchdog {
 public:
  static constexpr uint16_t kDefaultTimeoutMs = 1000;

  explicit HostWatchdog(uint16_t timeoutMs = kDefaultTimeoutMs) : timeoutUs_(uint32_t{timeoutMs} * 1000u) {}
  void feed(uint32_t nowUs) { lastUs_ = nowUs; }
  // True once the host has been silent for the timeout. Wrap-safe for timeouts < 35 min.
  bool expired(uint32_t nowUs) const { return nowUs - lastUs_ >= timeoutUs_; }
  uint16_t timeoutMs() const { return static_cast<uint16_t>(timeoutUs_ / 1000u); }

 private:
  uint32_t timeoutUs_;
  uint32_t lastUs_ = 0;
};

}  // namespace pneumarc
