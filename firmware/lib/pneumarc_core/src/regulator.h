// Pressure command -> MCP4725 DAC code, per regulator channel (segments 2, 3, 4). The formula,
// rounding rule and defaults are documented in shared/calibration.md, which the host and the
// simulator follow too:
//
//   code = floor(offset + gain * p + 1/2), clamped to [0, kDacMaxCode],
//   with p = min(pressure, maxPressure), offset in codes, gain in codes per psi, p in psi.
//
// The calibration is held in exact decimal integers: offset in milli-codes, gain in milli-codes
// per psi, pressures in milli-psi. Then gain * p_mpsi is in micro-codes, and
//   code = floor((offsetMilliCodes + floor(gain * p_mpsi / 1000) + 500) / 1000)
// equals the formula above exactly (dropping the sub-milli-code remainder b < 1000 micro-codes
// cannot move an integer milli-code sum across a multiple of 1000).
#pragma once

#include <stdint.h>

#include "status.h"

namespace pneumarc {

// MCP4725: 12-bit DAC, codes 0..4095 (Microchip DS22039D; mcp4725.h's kMaxCode).
constexpr uint16_t kDacMaxCode = 4095;

// Number of regulator channels: one per driven segment (2, 3, 4).
constexpr uint8_t kRegulatorChannels = 3;

// Default calibration: the regulator spans 0-30 psi over the full DAC range, so
// 4095 codes / 30 psi = 136.5 codes/psi, no offset, and commands are capped at 12 psi.
constexpr uint32_t kDefaultRegulatorSpanMpsi = 30000;
constexpr uint32_t kDefaultGainMilliCodesPerPsi = 136500;
constexpr int32_t kDefaultOffsetMilliCodes = 0;
constexpr uint16_t kDefaultMaxPressureMpsi = 12000;
static_assert(kDefaultGainMilliCodesPerPsi * kDefaultRegulatorSpanMpsi == kDacMaxCode * 1000000u,
              "the default gain must map the regulator span onto the full DAC range");

// Bounds on the offset: beyond them every code would be clamped.
constexpr int32_t kMaxOffsetMilliCodes = static_cast<int32_t>(kDacMaxCode) * 1000;
constexpr int32_t kMinOffsetMilliCodes = -kMaxOffsetMilliCodes;

struct ChannelCalibration {
  int32_t offsetMilliCodes;       // code at 0 psi, in 1/1000 code
  uint32_t gainMilliCodesPerPsi;  // codes per psi, in 1/1000 code
  uint16_t maxPressureMpsi;       // commands above this are clamped to it
};

constexpr ChannelCalibration kDefaultChannelCalibration = {kDefaultOffsetMilliCodes, kDefaultGainMilliCodesPerPsi,
                                                           kDefaultMaxPressureMpsi};

// kOk, or kInvalidArgument when the gain is 0, the offset is outside
// [kMinOffsetMilliCodes, kMaxOffsetMilliCodes], or gain * maxPressureMpsi does not fit in
// 32 bits (the bound that makes pressureToDacCode overflow-free).
Status validateCalibration(const ChannelCalibration& cal) PNEUMARC_NODISCARD;

struct DacCommand {
  uint16_t code;  // 0..kDacMaxCode
  bool clamped;   // the pressure exceeded maxPressureMpsi, or the code fell outside 0..4095
};

// The code for `pressureMpsi`. Precondition: validateCalibration(cal) == kOk (RegulatorMap
// guarantees it); use RegulatorMap rather than calling this with an unchecked calibration.
DacCommand pressureToDacCode(const ChannelCalibration& cal, uint16_t pressureMpsi);

// The calibrations of all channels, each validated when it is set. Starts at the defaults.
class RegulatorMap {
 public:
  RegulatorMap();

  // kInvalidArgument for channel >= kRegulatorChannels or an invalid calibration; the
  // channel then keeps its previous calibration.
  Status setCalibration(uint8_t channel, const ChannelCalibration& cal) PNEUMARC_NODISCARD;
  Status calibration(uint8_t channel, ChannelCalibration* out) const PNEUMARC_NODISCARD;

  // kInvalidArgument for a bad channel (and `out` untouched); never a code of 0 in its place.
  Status toDacCode(uint8_t channel, uint16_t pressureMpsi, DacCommand* out) const PNEUMARC_NODISCARD;

  // Channel i of `pressureMpsi` to `out[i]`, for the per-tick update of all regulators.
  void toDacCodes(const uint16_t pressureMpsi[kRegulatorChannels], DacCommand out[kRegulatorChannels]) const;

 private:
  ChannelCalibration cal_[kRegulatorChannels];
};

}  // namespace pneumarc
