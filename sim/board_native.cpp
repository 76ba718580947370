// The virtual rig's native board process (sim/PROTOCOL.md): the firmware's portable core and
// its Firmware class compiled for the PC, talking to the C device models of sim/devices/ on a
// simulated I2C bus, with a simulated clock and a simulated UART.
//
//   build/sim/board_native              speak the protocol on stdin/stdout
//   build/sim/board_native --bench N    run N 10 ms steps with constant inputs and a circular
//                                       waveform, no protocol; print us of CPU per step
//
// Simulated time is kept in picoseconds (2^64 ps = 213 days), so that the 86.8 us of a UART byte
// and the 22.5 us of an I2C byte at 400 kHz add up without drift. The firmware's clock is the
// time since its last power-on, in whole microseconds; the device models see the rig's time.
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <new>

#include "board_protocol.h"
#include "devices/ads1115_model.h"
#include "devices/i2c_model.h"
#include "devices/mcp4725_model.h"
#include "firmware.h"
#include "link.h"

namespace {

using pneumarc::Status;

constexpr uint64_t kPsPerUs = 1000000;
constexpr uint64_t kPollPs = 20 * kPsPerUs;  // PROTOCOL.md: poll() every 20 us of simulated time
// I2C at 400 kHz: 9 SCL periods per byte (8 data + ACK) = 22.5 us; 10 us per transaction for
// START, STOP and the bus-free time, as PROTOCOL.md and sampler.h's kDefaultI2cTiming say.
constexpr uint64_t kI2cBusHz = 400000;
constexpr uint64_t kI2cBytePs = 9 * 1000000 * kPsPerUs / kI2cBusHz;
constexpr uint64_t kI2cOverheadPs = 10 * kPsPerUs;
// UART 115200 baud 8N1: 10 bit times per byte = 86.806 us (rounded to the picosecond).
constexpr uint64_t kUartBytePs = (10 * 1000000 * kPsPerUs + pneumarc::wire::kBaudRate / 2) / pneumarc::wire::kBaudRate;
constexpr size_t kUartTxFifo = 64;  // the AVR core's SERIAL_TX_BUFFER_SIZE
constexpr size_t kRxQueueBytes = 4096;
constexpr uint32_t kDefaultStepUs = 10000;

// The rig's wiring: ADS1115 #0 at 0x48, #1 at 0x49 (P message inputs 0..3 and 4..7); MCP4725s
// for segments 2, 3, 4 at 0x60, 0x61, 0x62 (S message codes 0..2).
constexpr uint8_t kAdcAddress[2] = {0x48, 0x49};
constexpr uint8_t kDacAddress[3] = {0x60, 0x61, 0x62};
static_assert(pneumarc::kDefaultFirmwareConfig.adcAddress[0] == kAdcAddress[0] &&
                  pneumarc::kDefaultFirmwareConfig.adcAddress[1] == kAdcAddress[1],
              "the rig's ADCs are where the firmware looks for them");
static_assert(pneumarc::kDefaultFirmwareConfig.dacAddress[0] == kDacAddress[0] &&
                  pneumarc::kDefaultFirmwareConfig.dacAddress[1] == kDacAddress[1] &&
                  pneumarc::kDefaultFirmwareConfig.dacAddress[2] == kDacAddress[2],
              "the rig's DACs are where the firmware looks for them");

class Board;

// The firmware's clock: microseconds since its power-on.
class SimClock : public pneumarc::Clock {
 public:
  explicit SimClock(Board& board) : board_(board) {}
  uint32_t nowUs() override;

 private:
  Board& board_;
};

// Each transaction becomes START, address, bytes, STOP on the bus model, and charges its bus time.
class SimBus : public pneumarc::I2cBus {
 public:
  explicit SimBus(Board& board) : board_(board) {}
  Status write(uint8_t addr, const uint8_t* data, size_t len) override;
  Status read(uint8_t addr, uint8_t* data, size_t len) override;

 private:
  Board& board_;
};

// The UART transmitter: a 64-byte FIFO in front of a line that sends one byte per 86.8 us.
class SimUart : public pneumarc::ByteSink {
 public:
  explicit SimUart(Board& board) : board_(board) {}
  size_t availableForWrite() override;
  size_t write(const uint8_t* data, size_t len) override;

 private:
  Board& board_;
};

class Board {
 public:
  explicit Board(bool protocol) : protocol_(protocol), clock_(*this), bus_(*this), uart_(*this) {
    i2c_bus_init(&bus_model_);
    for (int i = 0; i < 2; ++i) {
      ads1115_init(&adc_[i], kAdcAddress[i]);
      attach(&adc_[i].dev);
    }
    for (int i = 0; i < 3; ++i) {
      mcp4725_init(&dac_[i], kDacAddress[i]);
      attach(&dac_[i].dev);
    }
  }
  ~Board() { destroyFirmware(); }

  // --- used by the I/O adapters ---
  uint64_t nowPs() const { return now_ps_; }
  uint64_t rigUs() const { return now_ps_ / kPsPerUs; }
  uint32_t firmwareUs() const { return static_cast<uint32_t>((now_ps_ - boot_ps_) / kPsPerUs); }
  void advance(uint64_t ps) { now_ps_ += ps; }
  i2c_bus_model* busModel() { return &bus_model_; }

  size_t txRoom() {
    updateTx();
    return kUartTxFifo - tx_count_;
  }
  size_t txWrite(const uint8_t* data, size_t len) {
    updateTx();
    size_t n = 0;
    for (; n < len && tx_count_ < kUartTxFifo; ++n) {
      if (tx_count_ == 0) tx_done_ps_ = now_ps_ + kUartBytePs;  // the line was idle: starts now
      tx_fifo_[(tx_head_ + tx_count_) % kUartTxFifo] = data[n];
      ++tx_count_;
    }
    return n;
  }

  // --- the protocol ---
  int runProtocol() {
    sendStep();  // sim_us = 0, before any firmware runs
    bp_flush();
    bp_message msg;
    for (;;) {
      if (bp_read(&msg) != 0) {
        if (feof(stdin)) return 0;  // the orchestrator went away: nothing more to do
        bp_fatal("malformed message on stdin (length over 1024 or read error)");
      }
      switch (msg.tag) {
        case BP_PLANT:
          onPlant(msg);
          bp_flush();
          break;
        case BP_RX:
          queueRx(msg.payload, msg.len);
          break;
        case BP_FAULT:
          onFault(msg);
          break;
        case BP_QUIT:
          bp_flush();
          return 0;
        default: {
          char text[64];
          snprintf(text, sizeof text, "unknown message tag 0x%02X", msg.tag);
          bp_fatal(text);
        }
      }
    }
  }

  // Runs one step: the inputs, then the firmware for step_us, then the S message.
  void step(uint32_t stepUs, const int32_t inputUv[BP_ADC_INPUTS]) {
    for (int i = 0; i < BP_ADC_INPUTS; ++i) ads1115_set_input_uv(&adc_[i / 4], i % 4, inputUv[i]);
    if (fw_ == nullptr) powerOn();
    step_end_ps_ += uint64_t{stepUs} * kPsPerUs;
    while (now_ps_ < step_end_ps_) {
      while (rx_count_ > 0 && rx_next_ps_ <= now_ps_) {
        const uint8_t byte = rx_[rx_head_];
        rx_head_ = (rx_head_ + 1) % kRxQueueBytes;
        --rx_count_;
        rx_next_ps_ += kUartBytePs;
        fw_->onRxByte(byte);
      }
      const uint64_t pollAt = now_ps_;
      fw_->poll();
      // The next poll 20 us after this one began, or at once if its bus traffic took longer.
      if (now_ps_ < pollAt + kPollPs) now_ps_ = pollAt + kPollPs;
    }
    updateTx();
    sendStep();
  }

  // Bytes for the firmware's receiver. They arrive at the line rate, the first one a byte time
  // after now (the start of the coming step) or after the byte before it, whichever is later.
  void queueRx(const uint8_t* data, size_t len) {
    if (len > kRxQueueBytes - rx_count_) bp_fatal("R: more than 4096 bytes waiting for the firmware's UART");
    if (rx_count_ == 0 && rx_next_ps_ < now_ps_ + kUartBytePs) rx_next_ps_ = now_ps_ + kUartBytePs;
    for (size_t i = 0; i < len; ++i) rx_[(rx_head_ + rx_count_ + i) % kRxQueueBytes] = data[i];
    rx_count_ += len;
  }

  // A power cycle: the device models and the firmware start over; the firmware's clock from 0.
  // Bytes still in either UART direction are lost. Injected faults and the ADC inputs stay.
  void powerCycle() {
    destroyFirmware();
    i2c_bus_reset(&bus_model_);
    tx_count_ = 0;
    rx_count_ = 0;
    sent_uart_ = false;
  }

  uint16_t dacCode(int i) const { return mcp4725_code(&dac_[i]); }
  const pneumarc::Firmware* firmware() const { return fw_; }
  uint64_t uartBytesOut() const { return uart_bytes_out_; }
  void setDiscardUart(bool discard) { discard_uart_ = discard; }

 private:
  void attach(i2c_device* dev) {
    if (i2c_bus_attach(&bus_model_, dev) != 0) bp_fatal("cannot attach a device model to the bus");
  }

  void powerOn() {
    boot_ps_ = now_ps_;
    fw_ = new (fw_storage_) pneumarc::Firmware(bus_, clock_, uart_);
    // A configuration that cannot run keeps the outputs at zero and says so in its info
    // frame and boot event, which the host sees; the board only notes it for a human.
    if (fw_->begin() != Status::kOk) fprintf(stderr, "board_native: Firmware::begin() reported a bad configuration\n");
  }

  void destroyFirmware() {
    if (fw_ != nullptr) fw_->~Firmware();
    fw_ = nullptr;
  }

  // Bytes whose last bit has left by now go out in U messages, in order.
  void updateTx() {
    while (tx_count_ > 0 && tx_done_ps_ <= now_ps_) {
      emitUart(tx_fifo_[tx_head_]);
      tx_head_ = (tx_head_ + 1) % kUartTxFifo;
      --tx_count_;
      tx_done_ps_ += kUartBytePs;  // the next byte follows back to back
    }
  }

  void emitUart(uint8_t byte) {
    sent_uart_ = true;
    ++uart_bytes_out_;
    if (discard_uart_) return;
    uart_out_[uart_len_++] = byte;
    if (uart_len_ == BP_UART_CHUNK) flushUart();
  }

  void flushUart() {
    if (uart_len_ > 0) bp_write(BP_UART, uart_out_, static_cast<uint16_t>(uart_len_));
    uart_len_ = 0;
  }

  void sendStep() {
    if (!protocol_) return;
    flushUart();
    const uint16_t codes[3] = {dacCode(0), dacCode(1), dacCode(2)};
    bp_send_step(step_end_ps_ / kPsPerUs, codes, sent_uart_ ? 1 : 0);
  }

  void onPlant(const bp_message& msg) {
    if (msg.len != 4 + 4 * BP_ADC_INPUTS) bp_fatal("P: payload must be 36 bytes (step_us u32, input_uv i32[8])");
    int32_t uv[BP_ADC_INPUTS];
    for (int i = 0; i < BP_ADC_INPUTS; ++i) uv[i] = bp_i32(msg.payload + 4 + 4 * i);
    step(bp_u32(msg.payload), uv);
  }

  void onFault(const bp_message& msg) {
    if (msg.len != 6) bp_fatal("F: payload must be 6 bytes (kind u8, addr u8, arg u32)");
    const uint8_t kind = msg.payload[0];
    const uint8_t addr = msg.payload[1];
    const uint32_t arg = bp_u32(msg.payload + 2);
    char text[80];
    switch (kind) {
      case BP_FAULT_NACK:
        if (addr >= 0x80) {
          snprintf(text, sizeof text, "F nack: 0x%02X is not a 7-bit I2C address", addr);
          bp_fatal(text);
        }
        i2c_bus_set_nack(&bus_model_, addr, arg != 0);
        return;
      case BP_FAULT_ADC_STUCK:
        for (int i = 0; i < 2; ++i) {
          if (adc_[i].dev.addr == addr) return ads1115_set_stuck(&adc_[i], arg != 0, rigUs());
        }
        snprintf(text, sizeof text, "F adc stuck: no ADS1115 at 0x%02X (they are at 0x48, 0x49)", addr);
        bp_fatal(text);
        return;
      case BP_FAULT_RESET:
        powerCycle();
        return;
      default:
        snprintf(text, sizeof text, "F: unknown fault kind %u (1 nack, 2 adc stuck, 3 reset)", kind);
        bp_fatal(text);
    }
  }

  bool protocol_;
  SimClock clock_;
  SimBus bus_;
  SimUart uart_;
  i2c_bus_model bus_model_;
  ads1115_model adc_[2];
  mcp4725_model dac_[3];
  alignas(pneumarc::Firmware) unsigned char fw_storage_[sizeof(pneumarc::Firmware)];
  pneumarc::Firmware* fw_ = nullptr;

  uint64_t now_ps_ = 0;
  uint64_t step_end_ps_ = 0;
  uint64_t boot_ps_ = 0;

  uint8_t tx_fifo_[kUartTxFifo];
  size_t tx_head_ = 0;
  size_t tx_count_ = 0;
  uint64_t tx_done_ps_ = 0;  // when the byte at the head has been sent
  bool sent_uart_ = false;
  uint64_t uart_bytes_out_ = 0;
  bool discard_uart_ = false;
  uint8_t uart_out_[BP_UART_CHUNK];
  size_t uart_len_ = 0;

  uint8_t rx_[kRxQueueBytes];
  size_t rx_head_ = 0;
  size_t rx_count_ = 0;
  uint64_t rx_next_ps_ = 0;  // when the next received byte is complete
};

uint32_t SimClock::nowUs() { return board_.firmwareUs(); }

Status SimBus::write(uint8_t addr, const uint8_t* data, size_t len) {
  i2c_bus_model* bus = board_.busModel();
  Status s = Status::kOk;
  board_.advance(kI2cBytePs);  // the address byte
  if (!i2c_bus_start(bus, addr, 0, board_.rigUs())) {
    s = Status::kNack;
  } else {
    for (size_t i = 0; i < len; ++i) {
      board_.advance(kI2cBytePs);
      if (!i2c_bus_write(bus, data[i], board_.rigUs())) {
        s = Status::kNack;  // the master stops at a data NACK
        break;
      }
    }
  }
  i2c_bus_stop(bus, board_.rigUs());
  board_.advance(kI2cOverheadPs);
  return s;
}

Status SimBus::read(uint8_t addr, uint8_t* data, size_t len) {
  i2c_bus_model* bus = board_.busModel();
  board_.advance(kI2cBytePs);
  if (!i2c_bus_start(bus, addr, 1, board_.rigUs())) {
    i2c_bus_stop(bus, board_.rigUs());
    board_.advance(kI2cOverheadPs);
    for (size_t i = 0; i < len; ++i) data[i] = 0xFF;
    return Status::kNack;
  }
  for (size_t i = 0; i < len; ++i) {
    board_.advance(kI2cBytePs);
    data[i] = i2c_bus_read(bus, board_.rigUs());
  }
  i2c_bus_stop(bus, board_.rigUs());
  board_.advance(kI2cOverheadPs);
  return Status::kOk;
}

size_t SimUart::availableForWrite() { return board_.txRoom(); }
size_t SimUart::write(const uint8_t* data, size_t len) { return board_.txWrite(data, len); }

// --bench N: the CPU cost of one 10 ms step, without the protocol's pipes.
int runBench(long steps) {
  Board board(false);
  board.setDiscardUart(true);
  int32_t uv[BP_ADC_INPUTS];
  for (int i = 0; i < BP_ADC_INPUTS; ++i) uv[i] = 1000000;  // 1.0 V
  uint16_t seq = 0;
  uint8_t frame[pneumarc::kMaxWireFrameBytes];
  // The paper's circular waveform at 10 psi, 10 s period, until stopped; a ping every 0.5 s.
  const pneumarc::wire::StartWaveform cmd{static_cast<uint8_t>(pneumarc::wire::Waveform::kCircular), 10000, 0, 10000};
  uint8_t payload[pneumarc::wire::kStartWaveformPayloadSize];
  pneumarc::wire::encode(cmd, payload);
  const pneumarc::wire::Header startHeader{static_cast<uint8_t>(pneumarc::wire::FrameType::kStartWaveform), seq++, 0};
  board.queueRx(frame, pneumarc::buildFrame(startHeader, payload, sizeof payload, frame));

  timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  for (long i = 0; i < steps; ++i) {
    if (i % 50 == 49) {
      const pneumarc::wire::Header ping{static_cast<uint8_t>(pneumarc::wire::FrameType::kPing), seq++, 0};
      board.queueRx(frame, pneumarc::buildFrame(ping, nullptr, 0, frame));
    }
    board.step(kDefaultStepUs, uv);
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  const double us = (t1.tv_sec - t0.tv_sec) * 1e6 + (t1.tv_nsec - t0.tv_nsec) / 1e3;
  const pneumarc::wire::Stats& st = board.firmware()->stats();
  printf("board_native bench: %ld steps of %u us in %.1f ms: %.2f us per step\n", steps, kDefaultStepUs, us / 1e3,
         us / static_cast<double>(steps));
  printf(
      "  firmware: %lu ticks, %lu late, %lu overrun, %lu adc nacks, %lu tx dropped; %llu UART bytes out;"
      " DAC codes %u %u %u\n",
      static_cast<unsigned long>(st.ticks), static_cast<unsigned long>(st.ticksLate),
      static_cast<unsigned long>(st.ticksOverrun), static_cast<unsigned long>(st.adcNacks),
      static_cast<unsigned long>(st.txDropped), static_cast<unsigned long long>(board.uartBytesOut()), board.dacCode(0),
      board.dacCode(1), board.dacCode(2));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 3 && strcmp(argv[1], "--bench") == 0) {
    const long steps = strtol(argv[2], nullptr, 10);
    if (steps <= 0) {
      fprintf(stderr, "board_native: --bench needs a positive number of steps, got '%s'\n", argv[2]);
      return 2;
    }
    return runBench(steps);
  }
  if (argc != 1) {
    fprintf(stderr,
            "usage: board_native            (the board protocol on stdin/stdout, sim/PROTOCOL.md)\n"
            "       board_native --bench N  (N steps of 10 ms without the protocol; prints us per step)\n");
    return 2;
  }
  static char outBuffer[1 << 16];
  setvbuf(stdout, outBuffer, _IOFBF, sizeof outBuffer);
  static Board board(true);  // static: the firmware and its buffers stay off the stack
  return board.runProtocol();
}
