/* Microchip MCP4725 (DS22039D) register-level model for the virtual rig's I2C bus.
 *
 *   - Write commands (§6.1, Table 6-2), told apart by the first byte after the address:
 *       C2 C1 = 00      fast mode, 2 bytes: 0 0 PD1 PD0 D11..D8, D7..D0 (Figure 6-1);
 *       C2 C1 C0 = 010  write DAC register, 3 bytes: C2 C1 C0 x x PD1 PD0 x, D11..D4,
 *                       D3..D0 x x x x (Figure 6-2);
 *       C2 C1 C0 = 011  the same, and the EEPROM too (RDY/BSY reads 0 for the EEPROM write
 *                       time, MCP4725_EEPROM_WRITE_US; EEPROM commands meanwhile are ignored);
 *       C2 = 1          reserved: counted as a protocol error, the rest of the transfer ignored.
 *     The register updates at the ACK of the command's last byte; a transfer may repeat the
 *     command (fast mode: byte pairs). A command cut short by STOP changes nothing and counts
 *     as a protocol error.
 *   - Read (§6.2, Figure 6-3): 5 bytes, repeating: status RDY/BSY POR x x x PD1 PD0 x, DAC
 *     register D11..D4, D3..D0 0000, EEPROM x PD1 PD0 x D11..D8, D7..D0.
 *   - Power-on reset: the DAC register and the PD bits load from the EEPROM, which is
 *     non-volatile (kept across a reset) and leaves the factory at code 800h, PD 00.
 *   - mcp4725_code() is the DAC register's code, or 0xFFFF when nothing has written it since
 *     the last reset (sim/PROTOCOL.md's S message), whatever the EEPROM loaded.
 */
#ifndef PNEUMARC_SIM_MCP4725_MODEL_H
#define PNEUMARC_SIM_MCP4725_MODEL_H

#include <stdint.h>

#include "i2c_model.h"

#ifdef __cplusplus
extern "C" {
#endif

enum {
  MCP4725_CODE_UNWRITTEN = 0xFFFF,
  MCP4725_FACTORY_CODE = 0x800,    /* EEPROM as shipped: mid-scale */
  MCP4725_EEPROM_WRITE_US = 50000, /* EEPROM write time tWRITE: 25 ms typical, 50 max */
};

typedef struct mcp4725_model {
  i2c_device dev; /* first member: the bus hands back an i2c_device* */
  uint16_t dac;   /* DAC register, 12 bits */
  uint8_t pd;     /* PD1 PD0 of the DAC register */
  uint16_t eeprom_code;
  uint8_t eeprom_pd;
  int written; /* a write command set the DAC register since the last reset */
  uint64_t eeprom_busy_until_us;
  /* The transfer in progress. */
  uint8_t cmd[3];
  uint8_t cmd_len; /* bytes of the current command: 2, 3, or 0 before its first byte */
  uint8_t cmd_pos;
  int ignore_rest; /* a reserved command: the rest of the transfer is ignored */
  uint8_t read_block[5];
  uint8_t read_pos;
  uint32_t writes; /* commands applied */
  uint32_t protocol_errors;
} mcp4725_model;

/* Power-on state at `addr` with the factory EEPROM. Attach &model->dev to a bus. */
void mcp4725_init(mcp4725_model* m, uint8_t addr);
void mcp4725_reset(mcp4725_model* m); /* power cycle: the EEPROM and the counters stay */
uint16_t mcp4725_code(const mcp4725_model* m);
uint16_t mcp4725_dac_register(const mcp4725_model* m); /* the code even before a write */
uint8_t mcp4725_power_down(const mcp4725_model* m);    /* PD1 PD0: 0 = output on */
uint32_t mcp4725_protocol_errors(const mcp4725_model* m);

#ifdef __cplusplus
}
#endif

#endif
