/* TI ADS1115 (SBAS444D) register-level model for the virtual rig's I2C bus.
 *
 *   - Pointer register (§9.6.1): the first byte of a write transfer; bits 7:2 must be 0.
 *     Two more bytes write the addressed register MSB first. A read transfer returns the
 *     addressed register MSB first.
 *   - Config (§9.6.3), reset 8583h. In single-shot mode (MODE = 1) a write with OS = 1 while
 *     no conversion runs starts one conversion of the MUX input at the written PGA and DR;
 *     it starts at the STOP of that write and takes 1/DR (rounded up to whole us) plus 25 us
 *     of power-up (§9.4.2.1). While it runs OS reads 0; afterwards OS reads 1 and Conversion
 *     holds clamp(round(input_uv * 32768 / FSR_uv), -32768, 32767), the input sampled at the
 *     start (§9.3.3: LSB = FSR / 32768; PGA 110 and 111 are +-0.256 V like 101).
 *     Differential MUX codes 000..011 convert AINp - AINn.
 *   - Continuous mode (MODE = 0) is not modelled: such a write is stored but counted as a
 *     protocol error and starts nothing. So are a write to the read-only Conversion
 *     register, reserved pointer bits, a register write cut short, and reads past 2 bytes.
 *   - Lo_thresh (reset 8000h) and Hi_thresh (reset 7FFFh) read and write; the comparator and
 *     the ALERT/RDY pin are not modelled.
 *   - Fault injection: ads1115_set_stuck() makes a running (or later) conversion never end,
 *     so OS keeps reading 0. The setting survives a reset (it is the test's, not the part's).
 */
#ifndef PNEUMARC_SIM_ADS1115_MODEL_H
#define PNEUMARC_SIM_ADS1115_MODEL_H

#include <stdint.h>

#include "i2c_model.h"

#ifdef __cplusplus
extern "C" {
#endif

enum { ADS1115_CHANNELS = 4 };

typedef struct ads1115_model {
  i2c_device dev; /* first member: the bus hands back an i2c_device* */
  int32_t input_uv[ADS1115_CHANNELS];
  /* Registers. config holds bits 14:0 as written; OS is read from `converting`. */
  uint16_t config;
  uint16_t conversion;
  uint16_t lo_thresh;
  uint16_t hi_thresh;
  uint8_t pointer;
  /* The transfer in progress. */
  uint8_t write_count; /* bytes received in this write transfer, saturating at 255 */
  uint8_t msb;
  uint8_t read_count;
  uint16_t read_value; /* register snapshot taken at the read's START */
  int start_at_stop;   /* an OS = 1 write awaits its STOP */
  /* The conversion. */
  int converting;
  int stuck;
  uint64_t done_at_us;
  int16_t result; /* computed from the input sampled at the start */
  uint32_t conversions_started;
  uint32_t protocol_errors;
} ads1115_model;

/* Power-on state at `addr` (0x48..0x4B), all inputs 0 V. Attach &model->dev to a bus. */
void ads1115_init(ads1115_model* m, uint8_t addr);
/* Power-on reset of the registers; the inputs, the stuck fault and the counters stay. */
void ads1115_reset(ads1115_model* m);
/* AIN`ch` (0..3) against GND in microvolts; ignored for ch > 3. */
void ads1115_set_input_uv(ads1115_model* m, int ch, int32_t uv);
/* `now_us` first completes a conversion due by then, so a fault set later cannot undo it. */
void ads1115_set_stuck(ads1115_model* m, int stuck, uint64_t now_us);
/* Completes a conversion that is due at `now_us` (the bus events do this themselves). */
void ads1115_update(ads1115_model* m, uint64_t now_us);
uint32_t ads1115_protocol_errors(const ads1115_model* m);
uint32_t ads1115_conversions_started(const ads1115_model* m);
/* The Config register as a read at `now_us` would return it (OS included). */
uint16_t ads1115_config_read(ads1115_model* m, uint64_t now_us);
/* Conversion time for DR[2:0] = `dr`: 1/DR rounded up to us, plus the 25 us power-up. */
uint32_t ads1115_conversion_us(unsigned dr);
/* clamp(round(uv * 32768 / FSR), -32768, 32767) for PGA[2:0] = `pga`, halves away from 0. */
int16_t ads1115_counts(int32_t uv, unsigned pga);

#ifdef __cplusplus
}
#endif

#endif
