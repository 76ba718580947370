// Fuzz run of the firmware's link: the frame decoder and the command dispatcher of the real
// Firmware class (fake I2C devices, clock and UART, as tests/firmware/test_firmware does), fed byte
// by byte with seeded random and mutated host frames: the golden vectors of shared/golden/frames.tsv
// as they are, with bits flipped, truncated, spliced, with zeros that break the COBS, long runs,
// oversize frames, random bytes, and well-formed frames of random type, length and field values.
// Built with AddressSanitizer and UndefinedBehaviorSanitizer by tools/fuzz_firmware.sh. After every
// input it checks, against the independent reading of reference_link.h:
//   - every frame between two delimiters is counted once: as received when valid, else under its
//     kind of error (framing, crc, length, type), the same kind the reference gives it;
//   - an input without a valid frame never reaches a DAC (no write at all) nor changes the mode;
//   - no DAC code ever exceeds the regulator's maximum pressure (12 psi, 136.5 codes/psi);
//   - every frame the firmware sends decodes;
//   - the firmware never reads or writes the EEPROM while a byte write runs (the fake EEPROM's
//     byte writes take kEepromWritePolls polls, 3.4 ms as on the ATmega, so commands arrive mid-write).
// Prints the count, the rejects by kind and the wall time; exits 1 on the first broken invariant.
//   fuzz_firmware [INPUTS] [SEED]
#include <stdio.h>
#include <stdlib.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "golden_tsv.h"
#include "reference_link.h"
#include "test_firmware/rig.h"

using namespace pneumarc;
using fuzzref::Verdict;

namespace {

// splitmix64 (Steele, Lea & Flood 2014): seeded, so a failing input is found again by its seed.
class Rng {
 public:
  explicit Rng(uint64_t seed) : s_(seed) {}
  uint64_t next() {
    uint64_t z = (s_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  uint32_t below(uint32_t n) { return static_cast<uint32_t>(next() % n); }
  uint8_t byte() { return static_cast<uint8_t>(next()); }

 private:
  uint64_t s_;
};

std::vector<uint8_t> fromHex(const std::string& hex) {
  std::vector<uint8_t> out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2)
    out.push_back(static_cast<uint8_t>(strtoul(hex.substr(i, 2).c_str(), nullptr, 16)));
  return out;
}

const char* kKindNames[] = {"ok", "framing", "crc", "length", "type"};

struct Golden {
  std::vector<std::vector<uint8_t>> frames;  // wire bytes without the delimiter
};

Golden loadGolden() {
  Golden g;
  const std::string path = findGoldenFile("PNEUMARC_GOLDEN_FRAMES", "shared/golden/frames.tsv");
  for (const auto& row : readGoldenRows(path)) {
    if (row.size() < 3) continue;
    std::vector<uint8_t> w = fromHex(row[2]);
    if (!w.empty() && w.back() == 0) w.pop_back();
    // The oracle must agree with the golden file's own verdicts before it judges the firmware.
    const Verdict v = fuzzref::judge(w, true);
    if (row[1] != kKindNames[static_cast<int>(v)]) {
      fprintf(stderr, "fuzz_firmware: the reference reads golden %s as %s, the file says %s\n", row[0].c_str(),
              kKindNames[static_cast<int>(v)], row[1].c_str());
      exit(1);
    }
    g.frames.push_back(w);
  }
  if (g.frames.size() < 10) {
    fprintf(stderr, "fuzz_firmware: %zu golden frames in %s\n", g.frames.size(), path.c_str());
    exit(1);
  }
  return g;
}

enum Mutation { kAsIs, kBitFlip, kTruncate, kSplice, kZero, kRun, kOversize, kRandom, kRandomValid, kMutationCount };
const char* kMutationNames[] = {"as is",    "bit flips", "truncated", "spliced",           "COBS-breaking zeros",
                                "long run", "oversize",  "random",    "well-formed random"};
static_assert(sizeof(kMutationNames) / sizeof(kMutationNames[0]) == kMutationCount, "a name for each mutation");

// A well-formed frame of any type (host, device, unknown) with a length near its type's and
// random fields: start_waveform and set_pressures with values in and out of range.
std::vector<uint8_t> randomWellFormed(Rng& rng, uint16_t seq) {
  const auto& host = fuzzref::kHostFrames;
  uint8_t type;
  int len;
  const uint32_t pick = rng.below(10);
  if (pick < 7) {
    const fuzzref::FrameSpec& f = host[rng.below(sizeof host / sizeof host[0])];
    type = f.id;
    len = f.payloadBytes;
    if (rng.below(5) == 0) len += static_cast<int>(rng.below(5)) - 2;
  } else if (pick < 9) {
    type = static_cast<uint8_t>(1 + rng.below(7));
    len = static_cast<int>(rng.below(12));
  } else {
    type = rng.byte();
    len = static_cast<int>(rng.below(12));
  }
  if (len < 0) len = 0;
  std::vector<uint8_t> payload(static_cast<size_t>(len));
  for (auto& b : payload) b = rng.below(4) == 0 ? 0 : rng.byte();
  if (type == 131 && len >= 1 && rng.below(2)) payload[0] = static_cast<uint8_t>(rng.below(6));  // a known waveform
  return fuzzref::wireFrame(type, seq, static_cast<uint32_t>(rng.next()), payload);
}

std::vector<uint8_t> makeInput(Rng& rng, const Golden& g, Mutation m, uint16_t seq) {
  const auto& pick = [&]() -> const std::vector<uint8_t>& {
    return g.frames[rng.below(static_cast<uint32_t>(g.frames.size()))];
  };
  std::vector<uint8_t> in;
  switch (m) {
    case kAsIs:
      in = pick();
      break;
    case kBitFlip: {
      in = pick();
      for (uint32_t k = 1 + rng.below(3); k > 0; --k)
        in[rng.below(static_cast<uint32_t>(in.size()))] ^= 1u << rng.below(8);
      break;
    }
    case kTruncate:
      in = pick();
      in.resize(rng.below(static_cast<uint32_t>(in.size())));
      break;
    case kSplice: {
      const auto& a = pick();
      const auto& b = pick();
      in.assign(a.begin(), a.begin() + rng.below(static_cast<uint32_t>(a.size()) + 1));
      in.insert(in.end(), b.begin() + rng.below(static_cast<uint32_t>(b.size()) + 1), b.end());
      break;
    }
    case kZero: {
      in = pick();
      for (uint32_t k = 1 + rng.below(2); k > 0; --k) {
        const uint32_t at = rng.below(static_cast<uint32_t>(in.size()) + 1);
        if (rng.below(2)) {
          in.insert(in.begin() + at, 0);
        } else if (at < in.size()) {
          in[at] = 0;
        }
      }
      break;
    }
    case kRun:
      in.assign(1 + rng.below(600), rng.below(8) == 0 ? 0xFF : static_cast<uint8_t>(1 + rng.below(255)));
      break;
    case kOversize:
      in.resize(fuzzref::kMaxHostFrameBytes + 1 + rng.below(300));
      for (auto& b : in) b = static_cast<uint8_t>(1 + rng.below(255));
      break;
    case kRandom:
      in.resize(rng.below(64));
      for (auto& b : in) b = rng.byte();
      break;
    default:
      in = randomWellFormed(rng, seq);
      in.pop_back();  // the delimiter: every input gets one below
      break;
  }
  in.push_back(0);
  return in;
}

struct Counts {
  uint64_t inputs = 0, frames = 0, bytes = 0;
  uint64_t verdicts[5] = {};
  uint64_t mutations[kMutationCount] = {};
  uint64_t dacWritesByCommands = 0;
  uint64_t acks = 0, errors[10] = {};  // the replies, errors by code (1..9, 0: another)
  uint64_t eepromWrites = 0;           // bytes the firmware wrote to the EEPROM
};

// The ATmega's 3.4 ms per EEPROM byte, in polls of the run below (every 250 us).
constexpr int kEepromWritePolls = 14;

uint64_t rxTotal(const wire::Stats& s) {
  return uint64_t{s.rxFrames} + s.rxCrcErrors + s.rxFramingErrors + s.rxLengthErrors + s.rxTypeErrors;
}

int dacWrites(const bench::Rig& rig) { return rig.dac[0].writes + rig.dac[1].writes + rig.dac[2].writes; }

[[noreturn]] void fail(uint64_t seed, uint64_t input, const std::vector<uint8_t>& bytes, const char* what) {
  fprintf(stderr, "fuzz_firmware: seed %llu input %llu: %s\n  input:", static_cast<unsigned long long>(seed),
          static_cast<unsigned long long>(input), what);
  for (uint8_t b : bytes) fprintf(stderr, " %02x", b);
  fprintf(stderr, "\n");
  exit(1);
}

// The fake EEPROM's misuse counters must stay at 0: no write while a write runs, none past the
// end, no read while a write runs (the ATmega cannot).
void checkEeprom(uint64_t seed, uint64_t input, const std::vector<uint8_t>& bytes, const bench::Rig& rig) {
  if (rig.nv.misuse != 0) fail(seed, input, bytes, "the firmware wrote the EEPROM while busy or past its end");
  if (rig.nv.readsWhileBusy != 0) fail(seed, input, bytes, "the firmware read the EEPROM while a write ran");
}

}  // namespace

int main(int argc, char** argv) {
  const uint64_t inputs = argc > 1 ? strtoull(argv[1], nullptr, 10) : 1000000;
  const uint64_t seed = argc > 2 ? strtoull(argv[2], nullptr, 10) : 1;
  const Golden golden = loadGolden();
  Rng rng(seed);
  Counts c;
  // DS22039D / shared/calibration.md: 4095 codes over 0-30 psi, the regulators capped at 12 psi.
  const uint32_t maxCode = (uint32_t{kDefaultFirmwareConfig.regulator[0].maxPressureMpsi} * 4095 + 29999) / 30000;
  std::unique_ptr<bench::Rig> rig;
  const auto started = std::chrono::steady_clock::now();
  double worstUs = 0;
  uint16_t seq = 0;
  for (uint64_t i = 0; i < inputs; ++i) {
    if (i % 20000 == 0) {  // a fresh board now and then: a boot, and bounded memory in the fakes
      if (rig) c.eepromWrites += static_cast<uint64_t>(rig->nv.writes);
      rig.reset(new bench::Rig());
      rig->nv.busyPolls = kEepromWritePolls;
      if (rig->fw.begin() != Status::kOk) fail(seed, i, {}, "begin() failed on the default configuration");
    }
    const Mutation m = static_cast<Mutation>(rng.below(kMutationCount));
    const std::vector<uint8_t> in = makeInput(rng, golden, m, seq++);
    ++c.mutations[m];
    // The reference's reading: the frames between delimiters, and how many are valid.
    uint64_t expected[5] = {};
    std::vector<uint8_t> segment;
    for (uint8_t b : in) {
      if (b != 0) {
        segment.push_back(b);
        continue;
      }
      if (!segment.empty()) ++expected[static_cast<int>(fuzzref::judge(segment))];
      segment.clear();
    }
    const wire::Stats before = rig->fw.stats();
    const int writesBefore = dacWrites(*rig);
    const bool activeBefore = rig->fw.outputsActive();
    const auto t0 = std::chrono::steady_clock::now();
    for (uint8_t b : in) rig->fw.onRxByte(b);
    const double us = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    if (us > worstUs) worstUs = us;
    const wire::Stats& after = rig->fw.stats();
    const uint64_t got[5] = {after.rxFrames - before.rxFrames, after.rxFramingErrors - before.rxFramingErrors,
                             after.rxCrcErrors - before.rxCrcErrors, after.rxLengthErrors - before.rxLengthErrors,
                             after.rxTypeErrors - before.rxTypeErrors};
    uint64_t frames = 0;
    for (int k = 0; k < 5; ++k) {
      frames += expected[k];
      if (got[k] != expected[k]) {
        char what[160];
        snprintf(what, sizeof what, "%s (%s): the firmware counted %llu %s frames, the reference %llu",
                 kMutationNames[m], "counters", static_cast<unsigned long long>(got[k]), kKindNames[k],
                 static_cast<unsigned long long>(expected[k]));
        fail(seed, i, in, what);
      }
    }
    if (rxTotal(after) - rxTotal(before) != frames) fail(seed, i, in, "the counters do not add up to the frames");
    if (expected[0] == 0 && (dacWrites(*rig) != writesBefore || rig->fw.outputsActive() != activeBefore)) {
      fail(seed, i, in, "an input without a valid frame reached the DACs");
    }
    c.dacWritesByCommands += static_cast<uint64_t>(dacWrites(*rig) - writesBefore);
    c.frames += frames;
    c.bytes += in.size();
    for (int k = 0; k < 5; ++k) c.verdicts[k] += expected[k];
    ++c.inputs;
    // Time passes between inputs (0-3 ms): ticks run, a started waveform reaches the DACs.
    rig->run(rng.below(3000), 250);
    for (const auto& d : rig->dac) {
      if (d.code != 0xFFFF && d.code > maxCode) fail(seed, i, in, "a DAC code above the regulator's maximum pressure");
    }
    if (rig->link.bad != 0) fail(seed, i, in, "the firmware sent a frame that does not decode");
    checkEeprom(seed, i, in, *rig);
    for (const auto& f : rig->link.frames) {
      if (f.header.type == static_cast<uint8_t>(wire::FrameType::kAck)) ++c.acks;
      if (f.header.type == static_cast<uint8_t>(wire::FrameType::kError))
        ++c.errors[f.payload[3] < 10 ? f.payload[3] : 0];
    }
    rig->link.frames.clear();
  }
  if (rig) c.eepromWrites += static_cast<uint64_t>(rig->nv.writes);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  printf("fuzz_firmware: %llu inputs (%llu frames, %llu bytes), seed %llu, %.1f s wall, worst input %.0f us\n",
         static_cast<unsigned long long>(c.inputs), static_cast<unsigned long long>(c.frames),
         static_cast<unsigned long long>(c.bytes), static_cast<unsigned long long>(seed), wall, worstUs);
  printf("  frames: %llu valid, rejected %llu framing, %llu crc, %llu length, %llu type\n",
         static_cast<unsigned long long>(c.verdicts[0]), static_cast<unsigned long long>(c.verdicts[1]),
         static_cast<unsigned long long>(c.verdicts[2]), static_cast<unsigned long long>(c.verdicts[3]),
         static_cast<unsigned long long>(c.verdicts[4]));
  printf("  inputs:");
  for (int m = 0; m < kMutationCount; ++m)
    printf("%s %llu %s", m ? "," : "", static_cast<unsigned long long>(c.mutations[m]), kMutationNames[m]);
  printf("\n  replies: %llu acks, errors by code 1-9:", static_cast<unsigned long long>(c.acks));
  for (int k = 1; k < 10; ++k) printf(" %llu", static_cast<unsigned long long>(c.errors[k]));
  printf("; DAC writes by valid commands: %llu; EEPROM bytes written: %llu\n",
         static_cast<unsigned long long>(c.dacWritesByCommands), static_cast<unsigned long long>(c.eepromWrites));
  return 0;
}
