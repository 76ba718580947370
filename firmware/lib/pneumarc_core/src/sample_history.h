// Mirrored ring buffer of the last kLags samples of up to kChannels channels.
//
// Every sample is stored twice, at `pos` and at `pos + kLags`, and the write position moves
// downwards. The kLags most recent samples of a channel are therefore always one contiguous
// run starting at `window(c)`, newest first: window(c)[k] is the sample pushed k ticks ago.
// The readout's multiply-accumulate kernel walks that run with post-incremented pointers and
// never tests for a wrap. All channels share the write position, so the window of channel
// c + 1 starts exactly kRowStride elements after the window of channel c.
//
// Before kLags samples have been pushed, the older slots hold 0 (for the readout: a centred
// sample equal to the training mean) and warm() is false.
#pragma once

#include <stdint.h>

namespace pneumarc {

template <uint8_t kChannels, uint8_t kLags>
class SampleHistory {
 public:
  static_assert(kChannels >= 1, "a history needs at least one channel");
  static_assert(kLags >= 1 && kLags <= 127, "kLags must be 1..127 so that a row (2 * kLags samples) fits uint8");

  // Distance in samples from the window of one channel to the window of the next.
  static constexpr uint8_t kRowStride = 2 * kLags;

  SampleHistory() { clear(); }

  // Zeros every slot and forgets how many samples were pushed.
  void clear() {
    for (uint8_t c = 0; c < kChannels; ++c) {
      for (uint8_t j = 0; j < kRowStride; ++j) rows_[c][j] = 0;
    }
    pos_ = 0;
    filled_ = 0;
  }

  // Stores one sample for each of the first `channels` channels (channels <= kChannels; the
  // others keep their contents).
  void push(const int16_t* samples, uint8_t channels) {
    pos_ = (pos_ == 0 ? kLags : pos_) - 1;
    for (uint8_t c = 0; c < channels; ++c) {
      rows_[c][pos_] = samples[c];
      rows_[c][pos_ + kLags] = samples[c];
    }
    if (filled_ < kLags) ++filled_;
  }

  // The kLags most recent samples of channel c, contiguous, newest first.
  const int16_t* window(uint8_t c) const { return &rows_[c][pos_]; }

  // Number of real samples in the window, 0..kLags.
  uint8_t filled() const { return filled_; }

  // True once kLags samples have been pushed since the last clear().
  bool warm() const { return filled_ == kLags; }

 private:
  int16_t rows_[kChannels][kRowStride];
  uint8_t pos_;     // start of the current window, 0..kLags-1
  uint8_t filled_;  // saturates at kLags
};

template <uint8_t kChannels, uint8_t kLags>
constexpr uint8_t SampleHistory<kChannels, kLags>::kRowStride;

}  // namespace pneumarc
