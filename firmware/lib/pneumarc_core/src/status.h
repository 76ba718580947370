// Status codes shared by every core component that can fail.
#pragma once

#include <stdint.h>

// GCC 5 (Debian's avr-gcc) has no [[nodiscard]]; the attribute below is its equivalent.
#define PNEUMARC_NODISCARD __attribute__((warn_unused_result))

namespace pneumarc {

enum class Status : uint8_t {
  kOk = 0,
  kNack,      // the I2C device did not acknowledge its address or a data byte
  kBusError,  // arbitration lost, bus stuck, or any other bus failure
  kTimeout,   // a wait passed its deadline
  kBusy,      // the operation cannot start until the previous one finishes
  kNotReady,  // nothing to collect yet; call again later
  kInvalidArgument,
  kCount
};

// Name of a status for logs and tests; never returns nullptr.
const char* statusName(Status s);

}  // namespace pneumarc
