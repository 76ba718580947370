// Reader for shared/golden/readout_vectors.tsv, the integer readout's golden vectors, which
// tests/host/test_readout_golden.py reads too (tools/make_readout_golden.py writes them).
#pragma once

#include <stdint.h>
#include <stdlib.h>

#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

struct ReadoutGoldenCase {
  std::string name;
  std::string kind;  // spec | random | realistic | adversarial
  std::map<std::string, std::vector<int64_t>> fields;

  // The one value of a scalar field, or `fallback` (and a failed lookup) when it is missing.
  int64_t one(const std::string& key, int64_t fallback = -1) const {
    auto it = fields.find(key);
    return it == fields.end() || it->second.size() != 1 ? fallback : it->second[0];
  }
  const std::vector<int64_t>& many(const std::string& key) const {
    static const std::vector<int64_t> kEmpty;
    auto it = fields.find(key);
    return it == fields.end() ? kEmpty : it->second;
  }
};

// $PNEUMARC_READOUT_GOLDEN, else shared/golden/readout_vectors.tsv in the working directory or
// one of its parents (PlatformIO runs test programs from the project root).
inline std::string readoutGoldenPath() {
  if (const char* env = getenv("PNEUMARC_READOUT_GOLDEN")) return env;
  std::string prefix;
  for (int up = 0; up < 6; ++up, prefix += "../") {
    const std::string candidate = prefix + "shared/golden/readout_vectors.tsv";
    if (std::ifstream(candidate).good()) return candidate;
  }
  return "shared/golden/readout_vectors.tsv";
}

inline std::vector<ReadoutGoldenCase> loadReadoutGolden() {
  std::vector<ReadoutGoldenCase> out;
  std::ifstream in(readoutGoldenPath());
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream cols(line);
    ReadoutGoldenCase c;
    std::string fields;
    std::getline(cols, c.name, '\t');
    std::getline(cols, c.kind, '\t');
    std::getline(cols, fields, '\t');
    std::istringstream kvs(fields);
    std::string kv;
    while (kvs >> kv) {
      const size_t eq = kv.find('=');
      if (eq == std::string::npos) continue;
      std::istringstream vals(kv.substr(eq + 1));
      std::string item;
      std::vector<int64_t> nums;
      while (std::getline(vals, item, ',')) nums.push_back(strtoll(item.c_str(), nullptr, 10));
      c.fields[kv.substr(0, eq)] = nums;
    }
    out.push_back(c);
  }
  return out;
}
