// What the readers of shared/golden/*.tsv have in common: finding the file, and the last column's
// `key=v1,v2,... key=...` fields as integers.
#pragma once

#include <stdint.h>
#include <stdlib.h>

#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

using GoldenFields = std::map<std::string, std::vector<int64_t>>;

// $envVar, else `relativePath` in the working directory or one of its parents (PlatformIO runs
// test programs from the project root).
inline std::string findGoldenFile(const char* envVar, const std::string& relativePath) {
  if (const char* env = getenv(envVar)) return env;
  std::string prefix;
  for (int up = 0; up < 6; ++up, prefix += "../") {
    const std::string candidate = prefix + relativePath;
    if (std::ifstream(candidate).good()) return candidate;
  }
  return relativePath;
}

inline GoldenFields parseGoldenFields(const std::string& text) {
  GoldenFields out;
  std::istringstream kvs(text);
  std::string kv;
  while (kvs >> kv) {
    const size_t eq = kv.find('=');
    if (eq == std::string::npos) continue;
    std::istringstream vals(kv.substr(eq + 1));
    std::string item;
    std::vector<int64_t> nums;
    while (std::getline(vals, item, ',')) nums.push_back(strtoll(item.c_str(), nullptr, 10));
    out[kv.substr(0, eq)] = nums;
  }
  return out;
}

// The data lines of the file (not empty, not a # comment), split at tabs.
inline std::vector<std::vector<std::string>> readGoldenRows(const std::string& path) {
  std::vector<std::vector<std::string>> rows;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream cols(line);
    std::vector<std::string> row;
    std::string col;
    while (std::getline(cols, col, '\t')) row.push_back(col);
    rows.push_back(row);
  }
  return rows;
}
