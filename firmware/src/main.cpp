// The Arduino sketch: wires the portable firmware to Wire, Serial, micros() and the EEPROM.
// Everything the firmware does lives in firmware/lib/pneumarc_core (no Arduino.h there).
#include <Arduino.h>

#include "arduino_io.h"
#include "firmware.h"

namespace {
pneumarc::WireBus bus;
pneumarc::SerialSink link(Serial);
pneumarc::MicrosClock clock;
pneumarc::EepromStore eeprom;
pneumarc::Firmware firmware(bus, clock, link, eeprom);
}  // namespace

void setup() {
  Serial.begin(pneumarc::wire::kBaudRate);
  bus.begin();
  // A bad configuration keeps the outputs at zero and is reported in the boot event and
  // the info frame; there is nothing more useful to do with the status here.
  (void)firmware.begin();
}

void loop() {
  while (Serial.available() > 0) firmware.onRxByte(static_cast<uint8_t>(Serial.read()));
  firmware.poll();
}
