#include "mcp4725_model.h"

/* Command and bit positions from DS22039D, Table 6-2 and Figures 6-1..6-3. */
#define CMD_FAST_MASK 0xC0u /* C2 C1 = 00: fast mode */
#define CMD_MASK 0xE0u
#define CMD_WRITE_DAC 0x40u        /* C2 C1 C0 = 010 */
#define CMD_WRITE_DAC_EEPROM 0x60u /* 011 */
#define FAST_PD_SHIFT 4            /* byte 2 of fast mode: 0 0 PD1 PD0 D11..D8 */
#define WRITE_PD_SHIFT 1           /* byte 2 of write DAC: C2 C1 C0 x x PD1 PD0 x */
#define STATUS_RDY 0x80u           /* read byte 1: RDY/BSY POR x x x PD1 PD0 x */
#define STATUS_POR 0x40u
#define STATUS_PD_SHIFT 1
#define EEPROM_PD_SHIFT 5 /* read byte 4: x PD1 PD0 x D11..D8 */

static int eeprom_busy(const mcp4725_model* m, uint64_t now_us) { return now_us < m->eeprom_busy_until_us; }

static void apply(mcp4725_model* m, uint64_t now_us) {
  const uint8_t* c = m->cmd;
  if (m->cmd_len == 2) {
    m->pd = (uint8_t)((c[0] >> FAST_PD_SHIFT) & 3);
    m->dac = (uint16_t)(((c[0] & 0x0F) << 8) | c[1]);
  } else {
    m->pd = (uint8_t)((c[0] >> WRITE_PD_SHIFT) & 3);
    m->dac = (uint16_t)((c[1] << 4) | (c[2] >> 4));
    if ((c[0] & CMD_MASK) == CMD_WRITE_DAC_EEPROM) {
      if (eeprom_busy(m, now_us)) {
        ++m->protocol_errors; /* an EEPROM write while the last one runs */
      } else {
        m->eeprom_code = m->dac;
        m->eeprom_pd = m->pd;
        m->eeprom_busy_until_us = now_us + MCP4725_EEPROM_WRITE_US;
      }
    }
  }
  m->written = 1;
  ++m->writes;
}

static int dev_start(i2c_device* dev, int read, uint64_t now_us) {
  mcp4725_model* m = (mcp4725_model*)dev;
  m->cmd_len = 0;
  m->cmd_pos = 0;
  m->ignore_rest = 0;
  m->read_pos = 0;
  if (read) {
    m->read_block[0] = (uint8_t)((eeprom_busy(m, now_us) ? 0 : STATUS_RDY) | STATUS_POR | (m->pd << STATUS_PD_SHIFT));
    m->read_block[1] = (uint8_t)(m->dac >> 4);
    m->read_block[2] = (uint8_t)((m->dac & 0x0F) << 4);
    m->read_block[3] = (uint8_t)((m->eeprom_pd << EEPROM_PD_SHIFT) | (m->eeprom_code >> 8));
    m->read_block[4] = (uint8_t)(m->eeprom_code & 0xFF);
  }
  return 1;
}

static int dev_write(i2c_device* dev, uint8_t byte, uint64_t now_us) {
  mcp4725_model* m = (mcp4725_model*)dev;
  if (m->ignore_rest) return 1;
  if (m->cmd_pos == 0) {
    if ((byte & CMD_FAST_MASK) == 0) {
      m->cmd_len = 2;
    } else if ((byte & CMD_MASK) == CMD_WRITE_DAC || (byte & CMD_MASK) == CMD_WRITE_DAC_EEPROM) {
      m->cmd_len = 3;
    } else {
      ++m->protocol_errors; /* C2 = 1: reserved */
      m->ignore_rest = 1;
      return 1;
    }
  }
  m->cmd[m->cmd_pos++] = byte;
  if (m->cmd_pos == m->cmd_len) {
    apply(m, now_us);
    m->cmd_pos = 0;
  }
  return 1;
}

static uint8_t dev_read(i2c_device* dev, uint64_t now_us) {
  mcp4725_model* m = (mcp4725_model*)dev;
  (void)now_us;
  const uint8_t byte = m->read_block[m->read_pos];
  m->read_pos = (uint8_t)((m->read_pos + 1) % 5);
  return byte;
}

static void dev_stop(i2c_device* dev, uint64_t now_us) {
  mcp4725_model* m = (mcp4725_model*)dev;
  (void)now_us;
  if (m->cmd_pos != 0) ++m->protocol_errors; /* a command cut short: nothing changes */
  m->cmd_pos = 0;
  m->cmd_len = 0;
  m->ignore_rest = 0;
  m->read_pos = 0;
}

static void dev_reset(i2c_device* dev) { mcp4725_reset((mcp4725_model*)dev); }

void mcp4725_reset(mcp4725_model* m) {
  m->dac = m->eeprom_code;
  m->pd = m->eeprom_pd;
  m->written = 0;
  m->eeprom_busy_until_us = 0;
  m->cmd_len = 0;
  m->cmd_pos = 0;
  m->ignore_rest = 0;
  m->read_pos = 0;
}

void mcp4725_init(mcp4725_model* m, uint8_t addr) {
  m->dev.addr = addr;
  m->dev.start = dev_start;
  m->dev.write = dev_write;
  m->dev.read = dev_read;
  m->dev.stop = dev_stop;
  m->dev.reset = dev_reset;
  m->eeprom_code = MCP4725_FACTORY_CODE;
  m->eeprom_pd = 0;
  m->writes = 0;
  m->protocol_errors = 0;
  for (int i = 0; i < 5; ++i) m->read_block[i] = 0;
  mcp4725_reset(m);
}

uint16_t mcp4725_code(const mcp4725_model* m) { return m->written ? m->dac : (uint16_t)MCP4725_CODE_UNWRITTEN; }
uint16_t mcp4725_dac_register(const mcp4725_model* m) { return m->dac; }
uint8_t mcp4725_power_down(const mcp4725_model* m) { return m->pd; }
uint32_t mcp4725_protocol_errors(const mcp4725_model* m) { return m->protocol_errors; }
