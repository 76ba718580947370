// Readout weights, format v1 (shared/readout_format.md).
//
// UNTRAINED DEFAULT, written by hand. It is a placeholder until `host train` generates this
// file from a training run and overwrites it: all weights are zero and the bias is 0, so the
// readout outputs 0 mdeg whatever the pressures. Do not use it to estimate anything.
//
// Training metadata: none (untrained).
//   sensors:  all five pouches (indices 0..4), n_tau = 20 lags at 100 Hz
//   centres:  2667 counts = 0.5 V, the zero-pressure output of a 0.5-4.5 V transducer, at the
//             ADS1115's +/-6.144 V range (187.5 uV per count); a plausible resting baseline
//   shift:    16 (any value works with zero weights)
//
// Include this header only where its constants are needed; only readout.cpp uses its arrays at
// run time. It copies the weights into program memory on AVR, so this array takes no RAM there.
#pragma once

#include <stdint.h>

#define PNEUMARC_WEIGHTS_FORMAT 1

namespace pneumarc {

constexpr bool kReadoutTrained = false;
constexpr uint8_t kReadoutSensorCount = 5;
constexpr uint8_t kReadoutLags = 20;
constexpr uint8_t kReadoutSensors[kReadoutSensorCount] = {0, 1, 2, 3, 4};
constexpr int16_t kReadoutCentreCounts[kReadoutSensorCount] = {2667, 2667, 2667, 2667, 2667};
// kReadoutWeights[i][k] multiplies the centred sample of sensor kReadoutSensors[i] from k ticks ago.
constexpr int16_t kReadoutWeights[kReadoutSensorCount][kReadoutLags] = {
    {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
    {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
    {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
    {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
    {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
};
constexpr int64_t kReadoutBias = 0;  // units of 2^-kReadoutShift millidegrees
constexpr uint8_t kReadoutShift = 16;
// CRC-32/ISO-HDLC (zlib.crc32) of the canonical serialisation (shared/readout_format.md).
constexpr uint32_t kReadoutWeightsHash = 0x4CCFDC73u;

static_assert(kReadoutSensorCount >= 1 && kReadoutSensorCount <= 5, "1..5 sensors");
static_assert(kReadoutLags >= 1 && kReadoutLags <= 102, "1..102 lags");
static_assert(kReadoutSensorCount * kReadoutLags <= 511, "m * n_tau <= 511 terms (accumulator proof)");
static_assert(sizeof(kReadoutSensors) == kReadoutSensorCount, "one pouch index per sensor");
static_assert(sizeof(kReadoutCentreCounts) == 2 * kReadoutSensorCount, "one centre per sensor");
static_assert(sizeof(kReadoutWeights) == 2 * kReadoutSensorCount * kReadoutLags, "m x n_tau weights");
static_assert(kReadoutSensors[0] < kReadoutSensors[1] && kReadoutSensors[1] < kReadoutSensors[2] &&
                  kReadoutSensors[2] < kReadoutSensors[3] && kReadoutSensors[3] < kReadoutSensors[4] &&
                  kReadoutSensors[4] <= 4,
              "pouch indices 0..4, ascending, no repeats");
static_assert(kReadoutCentreCounts[0] >= 0 && kReadoutCentreCounts[1] >= 0 && kReadoutCentreCounts[2] >= 0 &&
                  kReadoutCentreCounts[3] >= 0 && kReadoutCentreCounts[4] >= 0,
              "centres 0..32767 counts");
static_assert(kReadoutBias > -(static_cast<int64_t>(1) << 46) && kReadoutBias < (static_cast<int64_t>(1) << 46),
              "|bias| < 2^46");
static_assert(kReadoutShift <= 30, "shift 0..30");

}  // namespace pneumarc
