/* The simulated I2C bus: routes byte-level events to the device at an address (i2c_model.h).
 * An address with no device, or one with NACK injection on, does not acknowledge, as on a
 * real bus where nothing pulls SDA low in the address's ACK slot. */
#include "i2c_model.h"

#include <string.h>

enum { I2C_ADDR_LIMIT = 128 }; /* 7-bit addresses */

void i2c_bus_init(i2c_bus_model* bus) { memset(bus, 0, sizeof *bus); }

static i2c_device* find(const i2c_bus_model* bus, uint8_t addr) {
  for (int i = 0; i < bus->count; ++i) {
    if (bus->devices[i]->addr == addr) return bus->devices[i];
  }
  return NULL;
}

int i2c_bus_attach(i2c_bus_model* bus, i2c_device* dev) {
  if (dev == NULL || dev->addr >= I2C_ADDR_LIMIT || bus->count >= I2C_BUS_MAX_DEVICES) return -1;
  if (find(bus, dev->addr) != NULL) return -1;
  bus->devices[bus->count++] = dev;
  return 0;
}

void i2c_bus_detach(i2c_bus_model* bus, i2c_device* dev) {
  for (int i = 0; i < bus->count; ++i) {
    if (bus->devices[i] != dev) continue;
    if (bus->active == dev) bus->active = NULL; /* gone mid-transfer: nobody answers the rest */
    for (int j = i + 1; j < bus->count; ++j) bus->devices[j - 1] = bus->devices[j];
    --bus->count;
    return;
  }
}

i2c_device* i2c_bus_device(const i2c_bus_model* bus, uint8_t addr) { return find(bus, addr); }

void i2c_bus_set_nack(i2c_bus_model* bus, uint8_t addr, int nack) {
  if (addr < I2C_ADDR_LIMIT) bus->nack[addr] = nack ? 1 : 0;
}

/* Injected faults (bus->nack) are the orchestrator's settings, not device state: they stay. */
void i2c_bus_reset(i2c_bus_model* bus) {
  bus->active = NULL;
  for (int i = 0; i < bus->count; ++i) {
    if (bus->devices[i]->reset) bus->devices[i]->reset(bus->devices[i]);
  }
}

int i2c_bus_start(i2c_bus_model* bus, uint8_t addr, int read, uint64_t now_us) {
  i2c_bus_stop(bus, now_us); /* a repeated START ends the transfer in progress */
  if (addr >= I2C_ADDR_LIMIT || bus->nack[addr]) return 0;
  i2c_device* dev = find(bus, addr);
  if (dev == NULL) return 0;
  if (dev->start && !dev->start(dev, read ? 1 : 0, now_us)) return 0;
  bus->active = dev;
  return 1;
}

int i2c_bus_write(i2c_bus_model* bus, uint8_t byte, uint64_t now_us) {
  i2c_device* dev = bus->active;
  if (dev == NULL || dev->write == NULL) return 0;
  return dev->write(dev, byte, now_us) ? 1 : 0;
}

uint8_t i2c_bus_read(i2c_bus_model* bus, uint64_t now_us) {
  i2c_device* dev = bus->active;
  if (dev == NULL || dev->read == NULL) return 0xFF; /* nobody drives SDA: it reads high */
  return dev->read(dev, now_us);
}

void i2c_bus_stop(i2c_bus_model* bus, uint64_t now_us) {
  i2c_device* dev = bus->active;
  bus->active = NULL;
  if (dev != NULL && dev->stop) dev->stop(dev, now_us);
}
