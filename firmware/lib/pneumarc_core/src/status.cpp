#include "status.h"

namespace pneumarc {

namespace {
const char* const kStatusNames[] = {
    "ok", "nack", "bus_error", "timeout", "busy", "not_ready", "invalid_argument",
};
static_assert(sizeof(kStatusNames) / sizeof(kStatusNames[0]) == static_cast<unsigned>(Status::kCount),
              "kStatusNames must list every Status");
}  // namespace

const char* statusName(Status s) {
  const unsigned i = static_cast<unsigned>(s);
  return i < static_cast<unsigned>(Status::kCount) ? kStatusNames[i] : "unknown";
}

}  // namespace pneumarc
