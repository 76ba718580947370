// Reader for shared/golden/frames.tsv, the wire-format vectors that the host tests read too.
#pragma once

#include <stdint.h>
#include <stdlib.h>

#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

struct GoldenVector {
  std::string name;
  std::string expect;  // ok | crc | length | type | framing
  std::vector<uint8_t> wire;
  std::map<std::string, std::vector<int64_t>> fields;
};

// Finds the file from $PNEUMARC_GOLDEN, else shared/golden/frames.tsv in the working
// directory or one of its parents (PlatformIO runs test programs from the project root).
inline std::string goldenPath() {
  if (const char* env = getenv("PNEUMARC_GOLDEN")) return env;
  std::string prefix;
  for (int up = 0; up < 6; ++up, prefix += "../") {
    const std::string candidate = prefix + "shared/golden/frames.tsv";
    if (std::ifstream(candidate).good()) return candidate;
  }
  return "shared/golden/frames.tsv";
}

inline std::vector<GoldenVector> loadGoldenVectors() {
  std::vector<GoldenVector> out;
  std::ifstream in(goldenPath());
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream cols(line);
    GoldenVector v;
    std::string hex, fields;
    std::getline(cols, v.name, '\t');
    std::getline(cols, v.expect, '\t');
    std::getline(cols, hex, '\t');
    std::getline(cols, fields, '\t');
    for (size_t i = 0; i + 1 < hex.size(); i += 2) {
      v.wire.push_back(static_cast<uint8_t>(strtoul(hex.substr(i, 2).c_str(), nullptr, 16)));
    }
    std::istringstream kvs(fields);
    std::string kv;
    while (kvs >> kv) {
      const size_t eq = kv.find('=');
      if (eq == std::string::npos) continue;
      std::istringstream vals(kv.substr(eq + 1));
      std::string item;
      std::vector<int64_t> nums;
      while (std::getline(vals, item, ',')) nums.push_back(strtoll(item.c_str(), nullptr, 10));
      v.fields[kv.substr(0, eq)] = nums;
    }
    out.push_back(v);
  }
  return out;
}
