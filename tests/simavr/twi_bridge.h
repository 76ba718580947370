// simavr's TWI master bridged to the virtual rig's I2C bus model (sim/devices/i2c_model.h), for
// the simavr harnesses under tests/simavr/.
//
// simavr 1.6's TWI master raises TWI_IRQ_OUTPUT with START (the SLA+R/W byte in `addr`), WRITE
// per data byte, READ per byte it wants and STOP, and takes the answer synchronously on
// TWI_IRQ_INPUT: an ACK message (data bit 0) or a READ message carrying the byte. No answer is
// a NACK. A repeated START is only a new START.
#ifndef PNEUMARC_TESTS_SIMAVR_TWI_BRIDGE_H_
#define PNEUMARC_TESTS_SIMAVR_TWI_BRIDGE_H_

#include <simavr/avr_twi.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_irq.h>
#include <stdint.h>

#include "i2c_model.h"

typedef struct {
  avr_t* avr;
  i2c_bus_model* bus;
  avr_irq_t* in;
  uint32_t cpu_hz;
  unsigned long starts, nacked;  // STARTs seen, and those no device acknowledged
} twi_bridge;

// Simulated time in microseconds: the MCU's cycles at its clock.
static uint64_t twi_bridge_now_us(const twi_bridge* b) { return b->avr->cycle / (b->cpu_hz / 1000000); }

static void twi_bridge_on_output(struct avr_irq_t* irq, uint32_t value, void* param) {
  (void)irq;
  twi_bridge* b = (twi_bridge*)param;
  avr_twi_msg_irq_t v;
  v.u.v = value;
  const uint8_t msg = v.u.twi.msg, addr = v.u.twi.addr;
  const uint64_t now = twi_bridge_now_us(b);
  if (msg & TWI_COND_STOP) i2c_bus_stop(b->bus, now);
  if (msg & TWI_COND_START) {
    ++b->starts;
    if (b->bus->active != NULL) i2c_bus_stop(b->bus, now); /* repeated START */
    if (i2c_bus_start(b->bus, addr >> 1, addr & 1, now)) {
      avr_raise_irq(b->in, avr_twi_irq_msg(TWI_COND_ACK, addr, 1));
    } else {
      ++b->nacked;
    }
    return;
  }
  if (b->bus->active == NULL) return;
  if (msg & TWI_COND_WRITE) {
    if (i2c_bus_write(b->bus, v.u.twi.data, now)) avr_raise_irq(b->in, avr_twi_irq_msg(TWI_COND_ACK, addr, 1));
  } else if (msg & TWI_COND_READ) {
    avr_raise_irq(b->in, avr_twi_irq_msg(TWI_COND_READ, addr, i2c_bus_read(b->bus, now)));
  }
}

// Connects `bus` to the TWI of `avr` (clocked at `cpu_hz`) through `b`, which must outlive the run.
static void twi_bridge_attach(twi_bridge* b, avr_t* avr, i2c_bus_model* bus, uint32_t cpu_hz) {
  b->avr = avr;
  b->bus = bus;
  b->cpu_hz = cpu_hz;
  b->starts = b->nacked = 0;
  b->in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), twi_bridge_on_output, b);
}

#endif  // PNEUMARC_TESTS_SIMAVR_TWI_BRIDGE_H_
