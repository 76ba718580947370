#include "readout.h"

#include "readout_weights.h"

#if PNEUMARC_WEIGHTS_FORMAT != 2
#error "readout_weights.h is not weights format v2: regenerate it with `host train` (shared/readout_format.md)"
#endif

namespace pneumarc {

namespace {

constexpr int32_t kInt32Max = 2147483647;
constexpr int32_t kInt32Min = -kInt32Max - 1;
constexpr uint32_t kCrc32Reflected = 0xEDB88320u;  // CRC-32/ISO-HDLC polynomial 0x04C11DB7, bit-reversed

constexpr bool sensorsValid(const uint8_t* sensors, uint8_t count) {
  for (uint8_t i = 0; i < count; ++i) {
    if (sensors[i] >= kMaxSensors) return false;
    if (i > 0 && sensors[i] <= sensors[i - 1]) return false;
  }
  return true;
}

constexpr bool centresValid(const int16_t* centres, uint8_t count) {
  for (uint8_t i = 0; i < count; ++i) {
    if (centres[i] < 0) return false;  // int16 cannot exceed kMaxCentreCounts
  }
  return true;
}

static_assert(sensorsValid(kReadoutSensors, kReadoutSensorCount), "readout_weights.h: sensors must be 0..4 ascending");
static_assert(centresValid(kReadoutCentreCounts, kReadoutSensorCount), "readout_weights.h: centres must be 0..32767");
static_assert(kReadoutSensorCount >= 1 && kReadoutSensorCount <= kMaxSensors, "readout_weights.h: 1..5 sensors");
static_assert(kReadoutLags >= 1 && kReadoutLags <= kMaxReadoutLags, "readout_weights.h: lags out of range");
static_assert(kReadoutShift <= kMaxReadoutShift, "readout_weights.h: shift out of range");
static_assert(kReadoutBias > -kReadoutBiasLimit && kReadoutBias < kReadoutBiasLimit,
              "readout_weights.h: |bias| >= 2^46");

// The default weights, copied at compile time out of readout_weights.h (whose arrays are plain
// constexpr, so the header is the same on every target and is never itself odr-used here) into
// one table that lives in program memory on AVR. This saves 2 * m * L bytes of RAM on the Uno.
struct DefaultWeights {
  int16_t w[kReadoutSensorCount * kReadoutLags];
};

constexpr DefaultWeights flattenDefaultWeights() {
  DefaultWeights out{};
  for (uint8_t i = 0; i < kReadoutSensorCount; ++i) {
    for (uint8_t k = 0; k < kReadoutLags; ++k) out.w[i * kReadoutLags + k] = kReadoutWeights[i][k];
  }
  return out;
}

constexpr DefaultWeights kDefaultWeights PNEUMARC_PROGMEM = flattenDefaultWeights();
static_assert(sizeof(kDefaultWeights) == sizeof(kReadoutWeights), "no padding in the flash copy");

const ReadoutModel kDefaultModel = {
    kReadoutSensorCount, kReadoutLags, kReadoutSensors, kReadoutCentreCounts,
    kDefaultWeights.w,   kReadoutBias, kReadoutShift,
};

uint32_t crcByte(uint32_t crc, uint8_t b) { return readoutCrc32Update(crc, &b, 1); }

uint32_t crcInt16(uint32_t crc, int16_t v) {
  const uint16_t u = static_cast<uint16_t>(v);
  const uint8_t le[2] = {static_cast<uint8_t>(u & 0xFF), static_cast<uint8_t>(u >> 8)};
  return readoutCrc32Update(crc, le, 2);
}

}  // namespace

Status validateReadoutModel(const ReadoutModel& model) {
  if (model.sensors == nullptr || model.centreCounts == nullptr || model.weights == nullptr) {
    return Status::kInvalidArgument;
  }
  if (model.sensorCount < 1 || model.sensorCount > kMaxSensors) return Status::kInvalidArgument;
  if (model.lags < 1 || model.lags > kMaxReadoutLags) return Status::kInvalidArgument;
  if (!sensorsValid(model.sensors, model.sensorCount)) return Status::kInvalidArgument;
  if (!centresValid(model.centreCounts, model.sensorCount)) return Status::kInvalidArgument;
  if (model.bias <= -kReadoutBiasLimit || model.bias >= kReadoutBiasLimit) return Status::kInvalidArgument;
  if (model.shift > kMaxReadoutShift) return Status::kInvalidArgument;
  return Status::kOk;
}

uint32_t readoutCrc32Update(uint32_t crc, const uint8_t* data, size_t len) {
  crc = ~crc;
  for (size_t i = 0; i < len; ++i) {
    crc ^= data[i];
    for (uint8_t bit = 0; bit < 8; ++bit) crc = (crc >> 1) ^ (kCrc32Reflected & (0u - (crc & 1u)));
  }
  return ~crc;
}

uint32_t readoutModelHash(const ReadoutModel& model) {
  uint32_t crc = 0;
  crc = crcByte(crc, kReadoutFormatVersion);
  crc = crcByte(crc, model.sensorCount);
  crc = crcByte(crc, model.lags);
  crc = readoutCrc32Update(crc, model.sensors, model.sensorCount);
  for (uint8_t i = 0; i < model.sensorCount; ++i) crc = crcInt16(crc, model.centreCounts[i]);
  const uint16_t terms = static_cast<uint16_t>(model.sensorCount) * model.lags;
  for (uint16_t j = 0; j < terms; ++j) crc = crcInt16(crc, readProgmemInt16(model.weights + j));
  const uint64_t bias = static_cast<uint64_t>(model.bias);
  for (uint8_t byte = 0; byte < 8; ++byte) crc = crcByte(crc, static_cast<uint8_t>(bias >> (8 * byte)));
  return crcByte(crc, model.shift);
}

const ReadoutModel& defaultReadoutModel() { return kDefaultModel; }

Status verifyDefaultReadoutModel() {
  return readoutModelHash(kDefaultModel) == kReadoutWeightsHash ? Status::kOk : Status::kInvalidArgument;
}

int64_t readoutDotPortable(const int16_t* weights, const int16_t* samples, uint8_t rows, uint8_t lags,
                           uint8_t rowStride) {
  int64_t acc = 0;
  for (uint8_t r = 0; r < rows; ++r) {
    const int16_t* d = samples + static_cast<uint16_t>(r) * rowStride;
    for (uint8_t k = 0; k < lags; ++k) acc += static_cast<int32_t>(readProgmemInt16(weights + k)) * d[k];  // <= 2^30
    weights += lags;
  }
  return acc;
}

int64_t readoutRoundShiftPortable(int64_t y, uint8_t shift) {
  if (shift == 0) return y;
  // floor((y + 2^(s-1)) / 2^s) == floor((floor(y / 2^(s-1)) + 1) / 2): the same rounding with
  // one variable 64-bit shift instead of two. `>>` of a negative value is an arithmetic shift
  // (floor) in GCC, as its manual documents.
  return ((y >> (shift - 1)) + 1) >> 1;
}

int32_t readoutFinish(int64_t acc, int64_t bias, uint8_t shift, bool* saturated) {
  const int64_t y = readoutRoundShift(acc + bias, shift);  // |acc + bias| < 2^39 + 2^46: no overflow
  *saturated = false;
  if (y > kInt32Max) {
    *saturated = true;
    return kInt32Max;
  }
  if (y < kInt32Min) {
    *saturated = true;
    return kInt32Min;
  }
  return static_cast<int32_t>(y);
}

}  // namespace pneumarc
