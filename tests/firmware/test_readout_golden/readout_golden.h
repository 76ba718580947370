// Reader for shared/golden/readout_vectors.tsv, the integer readout's golden vectors, which
// tests/host/test_readout_golden.py reads too (tools/make_readout_golden.py writes them).
#pragma once

#include <stdint.h>

#include <string>
#include <vector>

#include "../golden_tsv.h"

struct ReadoutGoldenCase {
  std::string name;
  std::string kind;  // spec | random | realistic | adversarial
  GoldenFields fields;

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
// one of its parents.
inline std::string readoutGoldenPath() {
  return findGoldenFile("PNEUMARC_READOUT_GOLDEN", "shared/golden/readout_vectors.tsv");
}

inline std::vector<ReadoutGoldenCase> loadReadoutGolden() {
  std::vector<ReadoutGoldenCase> out;
  for (const auto& row : readGoldenRows(readoutGoldenPath())) {
    ReadoutGoldenCase c;
    c.name = row.size() > 0 ? row[0] : "";
    c.kind = row.size() > 1 ? row[1] : "";
    c.fields = parseGoldenFields(row.size() > 2 ? row[2] : "");
    out.push_back(c);
  }
  return out;
}
