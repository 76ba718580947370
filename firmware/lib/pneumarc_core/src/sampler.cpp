#include "sampler.h"

namespace pneumarc {

static_assert(kPouchCount <= 8, "staleMask is a uint8_t");
static_assert(kPouchCount <= kAdcCount * ads1115::kChannelCount, "every pouch needs its own channel");

Status validatePouchMap(const PouchMap& map) {
  for (uint8_t i = 0; i < kPouchCount; ++i) {
    const PouchChannel& p = map.pouch[i];
    if (p.adc >= kAdcCount || p.channel >= ads1115::kChannelCount) return Status::kInvalidArgument;
    for (uint8_t j = 0; j < i; ++j) {
      if (map.pouch[j].adc == p.adc && map.pouch[j].channel == p.channel) return Status::kInvalidArgument;
    }
  }
  return Status::kOk;
}

Status acquisitionWorstCaseUs(const PouchMap& map, Ads1115DataRate dr, const I2cTiming& timing, uint32_t* us) {
  if (validatePouchMap(map) != Status::kOk || !ads1115DataRateValid(dr) || timing.busHz == 0 || us == nullptr) {
    return Status::kInvalidArgument;
  }
  uint32_t perAdc[kAdcCount] = {};
  for (uint8_t i = 0; i < kPouchCount; ++i) ++perAdc[map.pouch[i].adc];
  const uint32_t busPerConversion = ads1115StartBusUs(timing) + ads1115CollectBusUs(timing);
  const uint32_t step =
      ads1115StartBusUs(timing) + ads1115EarliestReadyUs(dr) + timing.pollLatencyUs + ads1115CollectBusUs(timing);
  uint32_t worst = 0;
  for (uint8_t a = 0; a < kAdcCount; ++a) {
    const uint32_t others = kPouchCount - perAdc[a];
    const uint32_t round = perAdc[a] * step + others * busPerConversion;
    if (round > worst) worst = round;
  }
  *us = worst;
  return Status::kOk;
}

Sampler::Sampler(Ads1115& adc0, Ads1115& adc1) : map_(kDefaultPouchMap), adc_{} {
  adc_[0].device = &adc0;
  adc_[1].device = &adc1;
  for (AdcState& a : adc_) a.status = Status::kOk;
  buildLists();
}

void Sampler::buildLists() {
  for (AdcState& a : adc_) a.pouchCount = 0;
  for (uint8_t i = 0; i < kPouchCount; ++i) {
    AdcState& a = adc_[map_.pouch[i].adc];
    a.pouches[a.pouchCount++] = i;
  }
}

Status Sampler::setMap(const PouchMap& map) {
  if (validatePouchMap(map) != Status::kOk) return Status::kInvalidArgument;
  if (running_) return Status::kBusy;
  map_ = map;
  buildLists();
  return Status::kOk;
}

void Sampler::fault(AdcState& a, Status s) {
  a.status = s;
  switch (s) {
    case Status::kNack:
      ++a.counters.nacks;
      break;
    case Status::kTimeout:
      ++a.counters.timeouts;
      break;
    case Status::kBusError:
      ++a.counters.busErrors;
      break;
    default:
      ++a.counters.other;
      break;
  }
}

void Sampler::startNext(AdcState& a) {
  if (a.next >= a.pouchCount) {
    a.status = Status::kOk;
    return;
  }
  const uint8_t pouch = a.pouches[a.next];
  const Status s = a.device->startConversion(map_.pouch[pouch].channel);
  if (s != Status::kOk) fault(a, s);
}

Status Sampler::start(uint32_t nowUs) {
  if (running_) return Status::kBusy;
  running_ = true;
  started_ = true;
  startUs_ = nowUs;
  staleMask_ = (1u << kPouchCount) - 1;
  for (AdcState& a : adc_) {
    a.next = 0;
    a.status = Status::kNotReady;
    startNext(a);
  }
  if (adc_[0].status != Status::kNotReady && adc_[1].status != Status::kNotReady) finish(nowUs);
  return Status::kOk;
}

Status Sampler::poll(uint32_t nowUs) {
  if (!started_) return Status::kInvalidArgument;
  if (!running_) return roundStatus_;
  bool working = false;
  for (AdcState& a : adc_) {
    if (a.status != Status::kNotReady) continue;
    int16_t value = 0;
    const Status s = a.device->collect(&value);
    if (s == Status::kOk) {
      const uint8_t pouch = a.pouches[a.next];
      counts_[pouch] = value;
      staleMask_ = static_cast<uint8_t>(staleMask_ & ~(1u << pouch));
      ++a.counters.conversions;
      ++a.next;
      startNext(a);
    } else if (s != Status::kNotReady) {
      fault(a, s);
    }
    if (a.status == Status::kNotReady) working = true;
  }
  if (working) return Status::kNotReady;
  finish(nowUs);
  return roundStatus_;
}

void Sampler::finish(uint32_t nowUs) {
  running_ = false;
  roundStatus_ = Status::kOk;
  for (const AdcState& a : adc_) {
    if (a.status != Status::kOk) {
      roundStatus_ = a.status;
      break;
    }
  }
  ++rounds_;
  if (staleMask_ != 0) ++faultedRounds_;
  lastRoundUs_ = nowUs - startUs_;
  if (lastRoundUs_ > maxRoundUs_) maxRoundUs_ = lastRoundUs_;
}

void Sampler::abort(uint32_t nowUs) {
  if (!running_) return;
  for (AdcState& a : adc_) {
    if (a.status == Status::kNotReady) {
      a.device->cancel();
      a.status = Status::kBusy;
    }
  }
  finish(nowUs);
}

uint32_t Sampler::totalNacks() const {
  uint32_t n = 0;
  for (const AdcState& a : adc_) n += a.counters.nacks;
  return n;
}

uint32_t Sampler::totalTimeouts() const {
  uint32_t n = 0;
  for (const AdcState& a : adc_) n += a.counters.timeouts;
  return n;
}

}  // namespace pneumarc
