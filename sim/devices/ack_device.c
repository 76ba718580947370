/* A generic I2C device that only acknowledges its address (ack_device.h). */
#include "ack_device.h"

#include <string.h>

static int ack_start(i2c_device* dev, int read, uint64_t now_us) {
  (void)dev;
  (void)read;
  (void)now_us;
  return 1;
}

static int nack_write(i2c_device* dev, uint8_t byte, uint64_t now_us) {
  (void)dev;
  (void)byte;
  (void)now_us;
  return 0;
}

void ack_device_init(ack_device_model* m) {
  memset(m, 0, sizeof *m);
  m->dev.start = ack_start;
  m->dev.write = nack_write; /* read, stop, reset: none (a read sees SDA high, 0xFF) */
}

int ack_device_set(i2c_bus_model* bus, ack_device_model* pool, int n, uint8_t addr, int present) {
  if (addr >= 0x80) return -1;
  ack_device_model* here = NULL;
  ack_device_model* spare = NULL;
  for (int i = 0; i < n; ++i) {
    if (pool[i].attached && pool[i].dev.addr == addr) here = &pool[i];
    if (!pool[i].attached && spare == NULL) spare = &pool[i];
  }
  if (here == NULL && i2c_bus_device(bus, addr) != NULL) return -1;
  if (!present) {
    if (here != NULL) {
      i2c_bus_detach(bus, &here->dev);
      here->attached = 0;
    }
    return 0;
  }
  if (here != NULL) return 0;
  if (spare == NULL) return -2;
  spare->dev.addr = addr;
  if (i2c_bus_attach(bus, &spare->dev) != 0) return -2; /* the bus is full */
  spare->attached = 1;
  return 0;
}
