// One acquisition round of the five sensing-column pouches P1..P5 over the two ADS1115s.
// Each pouch maps to {adc, channel}. The two ADCs convert in parallel; each walks its own
// pouches in pouch order, one single-shot conversion at a time. Nothing blocks: start() issues
// the first conversions, poll() collects finished ones and starts the next, until the round is
// complete. A pouch that could not be read keeps its previous count and is flagged stale.
//
// acquisitionWorstCaseUs() bounds the round's duration so that the firmware can report at
// start-up whether the tick period can be met.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "ads1115.h"
#include "status.h"

namespace pneumarc {

constexpr uint8_t kPouchCount = 5;
constexpr uint8_t kAdcCount = 2;

struct PouchChannel {
  uint8_t adc;      // 0 or 1: index into the sampler's ADCs
  uint8_t channel;  // 0..3: AINx against GND
};

struct PouchMap {
  PouchChannel pouch[kPouchCount];  // P1..P5
};

// The rig's wiring: P1..P4 on ADC 0 (0x48) AIN0..AIN3, P5 on ADC 1 (0x49) AIN0.
constexpr PouchMap kDefaultPouchMap = {{{0, 0}, {0, 1}, {0, 2}, {0, 3}, {1, 0}}};

// kOk when every adc < kAdcCount, every channel < 4 and no two pouches share an (adc, channel).
Status validatePouchMap(const PouchMap& map) PNEUMARC_NODISCARD;

// ---------------------------------------------------------------------------------------------
// Bus-time model. An I2C byte is 8 data bits plus ACK = 9 SCL periods; a transaction of n bytes
// (address byte included) takes n * 9 / busHz, plus a per-transaction overhead for START, STOP,
// the bus-free time between transactions (tBUF >= 1.3 us in fast mode) and the Wire library's
// call path and per-byte interrupt on the AVR. The overhead is an estimate (simavr does not
// time the bus), to be replaced by a measurement on the rig.
struct I2cTiming {
  uint32_t busHz;                  // SCL frequency
  uint16_t transactionOverheadUs;  // per transaction, see above
  uint16_t pollLatencyUs;          // longest gap between the data being ready and the next poll()
};

// 400 kHz fast mode, 10 us overhead per transaction, poll() called as soon as data is ready.
constexpr I2cTiming kDefaultI2cTiming = {400000, 10, 0};

// Bus time of `transactions` transactions totalling `bytes` bytes (address bytes included).
constexpr uint32_t i2cTransferUs(uint32_t bytes, uint32_t transactions, const I2cTiming& t) {
  return t.busHz == 0
             ? 0
             : (bytes * 9 * ads1115::kMicrosPerSecond + t.busHz - 1) / t.busHz + transactions * t.transactionOverheadUs;
}

// Starting a conversion: one write of address + pointer + Config MSB + LSB = 4 bytes.
// 90 us + overhead at 400 kHz.
constexpr uint32_t ads1115StartBusUs(const I2cTiming& t) { return i2cTransferUs(4, 1, t); }

// Collecting it: write pointer 01h (2 bytes), read Config (3), write pointer 00h (2), read
// Conversion (3): 10 bytes in 4 transactions, 225 us + overhead at 400 kHz (the "about 225 us
// per ADS1115 read" of TOOLCHAIN.md).
constexpr uint32_t ads1115CollectBusUs(const I2cTiming& t) { return i2cTransferUs(10, 4, t); }

// One MCP4725 Fast Mode write: address + 2 bytes. 68 us + overhead at 400 kHz.
constexpr uint32_t mcp4725FastWriteBusUs(const I2cTiming& t) { return i2cTransferUs(3, 1, t); }

// Worst-case duration of one fault-free round from start() to the poll() that completes it.
// For an ADC with n pouches, each conversion costs
//   step = start write + ads1115EarliestReadyUs(dr) + pollLatencyUs + collect reads,
// and the ADCs share one bus, so the other ADCs' bus traffic can delay it by at most their
// total bus time:
//   round = max over ADCs a of [ n_a * step + sum over b != a of n_b * (start + collect) ].
// (The idle check after a fault or at boot, and a conversion running into its timeout, are not
// part of a fault-free round.) kInvalidArgument for an invalid map, data rate or busHz 0.
Status acquisitionWorstCaseUs(const PouchMap& map, Ads1115DataRate dr, const I2cTiming& timing,
                              uint32_t* us) PNEUMARC_NODISCARD;

// ---------------------------------------------------------------------------------------------
struct AdcCounters {
  uint32_t conversions;  // collected successfully
  uint32_t nacks;        // kNack from a start or a collect
  uint32_t timeouts;     // kTimeout: conversion unfinished at its deadline, or a bus timeout
  uint32_t busErrors;    // kBusError: bus failure or Config read back other than written
  uint32_t other;        // kBusy (device still converting at a start) and anything else
};

class Sampler {
 public:
  Sampler(Ads1115& adc0, Ads1115& adc1);

  // Replaces the mapping. kInvalidArgument (mapping unchanged) for an invalid map, kBusy while
  // a round is running.
  Status setMap(const PouchMap& map) PNEUMARC_NODISCARD;
  const PouchMap& map() const { return map_; }

  // Starts a round: marks every pouch stale until it is read, and starts each ADC's first
  // conversion. kBusy if a round is running, else kOk (a device fault shows in poll()).
  Status start(uint32_t nowUs) PNEUMARC_NODISCARD;

  // Advances the round. kNotReady while it runs. Once complete: kOk if every pouch was read,
  // else the fault of the lowest-numbered ADC that failed (kNack, kTimeout, kBusError, ...);
  // later calls return the same until the next start(). kInvalidArgument before the first
  // start(). An ADC that fails stops for this round; its remaining pouches stay stale, the
  // other ADC carries on.
  Status poll(uint32_t nowUs) PNEUMARC_NODISCARD;

  // Ends a running round now (e.g. it overran its tick): pending conversions are cancelled,
  // unread pouches stay stale, and the round's status becomes kBusy. No-op when idle.
  void abort(uint32_t nowUs);

  bool running() const { return running_; }

  // Latest counts of P1..P5 (raw ADS1115 counts); a stale pouch holds its last good value (0
  // before it was ever read). Meaningful once poll() has reported completion.
  const int16_t* counts() const { return counts_; }
  int16_t count(uint8_t pouch) const { return pouch < kPouchCount ? counts_[pouch] : 0; }
  bool stale(uint8_t pouch) const { return pouch >= kPouchCount || ((staleMask_ >> pouch) & 1u) != 0; }
  uint8_t staleMask() const { return staleMask_; }  // bit i set: P(i+1) not read this round

  // This round's status of ADC `adc`: kNotReady while it works, kOk, or its fault.
  Status adcStatus(uint8_t adc) const { return adc < kAdcCount ? adc_[adc].status : Status::kInvalidArgument; }
  const AdcCounters& adcCounters(uint8_t adc) const { return adc_[adc < kAdcCount ? adc : 0].counters; }
  uint32_t totalNacks() const;
  uint32_t totalTimeouts() const;

  uint32_t rounds() const { return rounds_; }                // completed or aborted
  uint32_t faultedRounds() const { return faultedRounds_; }  // ended with a stale pouch
  uint32_t lastRoundUs() const { return lastRoundUs_; }      // start() to completion, measured
  uint32_t maxRoundUs() const { return maxRoundUs_; }

 private:
  struct AdcState {
    Ads1115* device;
    uint8_t pouches[ads1115::kChannelCount];  // pouch indices this ADC reads, in order
    uint8_t pouchCount;
    uint8_t next;   // index into pouches of the conversion in flight
    Status status;  // kNotReady while working
    AdcCounters counters;
  };

  void buildLists();
  void startNext(AdcState& a);
  void fault(AdcState& a, Status s);
  void finish(uint32_t nowUs);

  PouchMap map_;
  AdcState adc_[kAdcCount];
  int16_t counts_[kPouchCount] = {};
  uint8_t staleMask_ = (1u << kPouchCount) - 1;
  bool running_ = false;
  bool started_ = false;
  Status roundStatus_ = Status::kInvalidArgument;
  uint32_t startUs_ = 0;
  uint32_t rounds_ = 0;
  uint32_t faultedRounds_ = 0;
  uint32_t lastRoundUs_ = 0;
  uint32_t maxRoundUs_ = 0;
};

}  // namespace pneumarc
