// Reader for shared/golden/frames.tsv, the wire-format vectors that the host tests read too.
#pragma once

#include <stdint.h>
#include <stdlib.h>

#include <string>
#include <vector>

#include "golden_tsv.h"

struct GoldenVector {
  std::string name;
  std::string expect;  // ok | crc | length | type | framing
  std::vector<uint8_t> wire;
  GoldenFields fields;
};

// $PNEUMARC_GOLDEN, else shared/golden/frames.tsv in the working directory or one of its parents.
inline std::string goldenPath() { return findGoldenFile("PNEUMARC_GOLDEN", "shared/golden/frames.tsv"); }

inline std::vector<GoldenVector> loadGoldenVectors() {
  std::vector<GoldenVector> out;
  for (const auto& row : readGoldenRows(goldenPath())) {
    GoldenVector v;
    v.name = row.size() > 0 ? row[0] : "";
    v.expect = row.size() > 1 ? row[1] : "";
    const std::string hex = row.size() > 2 ? row[2] : "";
    for (size_t i = 0; i + 1 < hex.size(); i += 2) {
      v.wire.push_back(static_cast<uint8_t>(strtoul(hex.substr(i, 2).c_str(), nullptr, 16)));
    }
    v.fields = parseGoldenFields(row.size() > 3 ? row[3] : "");
    out.push_back(v);
  }
  return out;
}
