#include "ads1115_model.h"

#include <stddef.h>

/* Register facts from SBAS444D; names as in the datasheet's field tables. */
enum {
  PTR_CONVERSION = 0x00, /* §9.6.1, P[1:0] = 00 */
  PTR_CONFIG = 0x01,     /* 01 */
  PTR_LO_THRESH = 0x02,  /* 10 */
  PTR_HI_THRESH = 0x03,  /* 11 */
  PTR_RESERVED_MASK = 0xFC,
};
#define CONFIG_RESET 0x8583u /* §9.6.3 reset value */
#define CONFIG_OS 0x8000u
#define CONFIG_MUX_SHIFT 12
#define CONFIG_PGA_SHIFT 9
#define CONFIG_MODE_SINGLE 0x0100u
#define CONFIG_DR_SHIFT 5
#define LO_THRESH_RESET 0x8000u /* §9.6.4 */
#define HI_THRESH_RESET 0x7FFFu
#define POWER_UP_US 25u /* §9.4.2.1: "powers up in approximately 25 us" */

/* 1/DR in microseconds, rounded up, for DR[2:0] = 000..111: 8, 16, 32, 64, 128, 250, 475,
 * 860 SPS (§9.6.3). 1e6/128 = 7812.5, 1e6/475 = 2105.3, 1e6/860 = 1162.8. */
static const uint32_t kPeriodUs[8] = {125000, 62500, 31250, 15625, 7813, 4000, 2106, 1163};
/* FSR in microvolts for PGA[2:0] = 000..111 (§9.3.3, Table 3). */
static const int64_t kFsrUv[8] = {6144000, 4096000, 2048000, 1024000, 512000, 256000, 256000, 256000};

uint32_t ads1115_conversion_us(unsigned dr) { return kPeriodUs[dr & 7] + POWER_UP_US; }

int16_t ads1115_counts(int32_t uv, unsigned pga) {
  const int64_t fsr = kFsrUv[pga & 7];
  const int64_t num = (int64_t)uv * 32768;
  const int64_t q = num >= 0 ? (num + fsr / 2) / fsr : -((-num + fsr / 2) / fsr);
  if (q > 32767) return 32767;
  if (q < -32768) return -32768;
  return (int16_t)q;
}

void ads1115_update(ads1115_model* m, uint64_t now_us) {
  if (m->converting && !m->stuck && now_us >= m->done_at_us) {
    m->converting = 0;
    m->conversion = (uint16_t)m->result;
  }
}

uint16_t ads1115_config_read(ads1115_model* m, uint64_t now_us) {
  ads1115_update(m, now_us);
  return (uint16_t)((m->converting ? 0 : CONFIG_OS) | m->config);
}

static int32_t mux_input_uv(const ads1115_model* m, unsigned mux) {
  const int32_t* in = m->input_uv;
  switch (mux & 7) {
    case 0:
      return in[0] - in[1]; /* 000: AINP = AIN0, AINN = AIN1 */
    case 1:
      return in[0] - in[3]; /* 001: AIN0 - AIN3 */
    case 2:
      return in[1] - in[3]; /* 010: AIN1 - AIN3 */
    case 3:
      return in[2] - in[3]; /* 011: AIN2 - AIN3 */
    default:
      return in[mux & 3]; /* 100..111: AIN0..AIN3 - GND */
  }
}

static void start_conversion(ads1115_model* m, uint64_t now_us) {
  const unsigned mux = (m->config >> CONFIG_MUX_SHIFT) & 7;
  const unsigned pga = (m->config >> CONFIG_PGA_SHIFT) & 7;
  const unsigned dr = (m->config >> CONFIG_DR_SHIFT) & 7;
  m->result = ads1115_counts(mux_input_uv(m, mux), pga);
  m->converting = 1;
  m->done_at_us = now_us + ads1115_conversion_us(dr);
  ++m->conversions_started;
}

static void write_register(ads1115_model* m, uint16_t value) {
  switch (m->pointer) {
    case PTR_CONVERSION:
      ++m->protocol_errors; /* read-only */
      break;
    case PTR_CONFIG:
      m->config = (uint16_t)(value & ~CONFIG_OS); /* OS is not stored: it reads the state */
      if (!(value & CONFIG_MODE_SINGLE)) {
        ++m->protocol_errors; /* continuous conversion mode: not modelled */
      } else if ((value & CONFIG_OS) && !m->converting) {
        m->start_at_stop = 1; /* OS = 1 during a conversion has no effect */
      }
      break;
    case PTR_LO_THRESH:
      m->lo_thresh = value;
      break;
    default:
      m->hi_thresh = value;
      break;
  }
}

static uint16_t register_value(ads1115_model* m) {
  switch (m->pointer) {
    case PTR_CONVERSION:
      return m->conversion;
    case PTR_CONFIG:
      return (uint16_t)((m->converting ? 0 : CONFIG_OS) | m->config);
    case PTR_LO_THRESH:
      return m->lo_thresh;
    default:
      return m->hi_thresh;
  }
}

static int dev_start(i2c_device* dev, int read, uint64_t now_us) {
  ads1115_model* m = (ads1115_model*)dev;
  ads1115_update(m, now_us);
  m->write_count = 0;
  m->read_count = 0;
  m->start_at_stop = 0;
  if (read) m->read_value = register_value(m);
  return 1;
}

static int dev_write(i2c_device* dev, uint8_t byte, uint64_t now_us) {
  ads1115_model* m = (ads1115_model*)dev;
  (void)now_us;
  if (m->write_count == 0) {
    if (byte & PTR_RESERVED_MASK) ++m->protocol_errors;
    m->pointer = byte & 0x03;
  } else if (m->write_count == 1) {
    m->msb = byte;
  } else if (m->write_count == 2) {
    write_register(m, (uint16_t)((m->msb << 8) | byte));
  } else {
    ++m->protocol_errors; /* bytes past the register's two */
  }
  if (m->write_count < 255) ++m->write_count;
  return 1;
}

static uint8_t dev_read(i2c_device* dev, uint64_t now_us) {
  ads1115_model* m = (ads1115_model*)dev;
  (void)now_us;
  const uint8_t byte = (m->read_count & 1) ? (uint8_t)(m->read_value & 0xFF) : (uint8_t)(m->read_value >> 8);
  if (m->read_count >= 2) ++m->protocol_errors;
  if (m->read_count < 255) ++m->read_count;
  return byte;
}

static void dev_stop(i2c_device* dev, uint64_t now_us) {
  ads1115_model* m = (ads1115_model*)dev;
  if (m->write_count == 2) ++m->protocol_errors; /* pointer and half a register */
  if (m->start_at_stop) start_conversion(m, now_us);
  m->start_at_stop = 0;
  m->write_count = 0;
  m->read_count = 0;
}

static void dev_reset(i2c_device* dev) { ads1115_reset((ads1115_model*)dev); }

void ads1115_reset(ads1115_model* m) {
  m->config = (uint16_t)(CONFIG_RESET & ~CONFIG_OS);
  m->conversion = 0;
  m->lo_thresh = LO_THRESH_RESET;
  m->hi_thresh = HI_THRESH_RESET;
  m->pointer = PTR_CONVERSION;
  m->write_count = 0;
  m->msb = 0;
  m->read_count = 0;
  m->read_value = 0;
  m->start_at_stop = 0;
  m->converting = 0;
  m->done_at_us = 0;
  m->result = 0;
}

void ads1115_init(ads1115_model* m, uint8_t addr) {
  m->dev.addr = addr;
  m->dev.start = dev_start;
  m->dev.write = dev_write;
  m->dev.read = dev_read;
  m->dev.stop = dev_stop;
  m->dev.reset = dev_reset;
  for (int i = 0; i < ADS1115_CHANNELS; ++i) m->input_uv[i] = 0;
  m->stuck = 0;
  m->conversions_started = 0;
  m->protocol_errors = 0;
  ads1115_reset(m);
}

void ads1115_set_input_uv(ads1115_model* m, int ch, int32_t uv) {
  if (ch >= 0 && ch < ADS1115_CHANNELS) m->input_uv[ch] = uv;
}

void ads1115_set_stuck(ads1115_model* m, int stuck, uint64_t now_us) {
  ads1115_update(m, now_us);
  m->stuck = stuck ? 1 : 0;
}

uint32_t ads1115_protocol_errors(const ads1115_model* m) { return m->protocol_errors; }
uint32_t ads1115_conversions_started(const ads1115_model* m) { return m->conversions_started; }
