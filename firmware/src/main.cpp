// Placeholder sketch so the AVR builds have something to link; the Arduino layer replaces it.
// It touches Serial, Wire and the portable core so the build proves all three are found.
#include <Arduino.h>
#include <Wire.h>

#include "crc16.h"

void setup() {
  Serial.begin(115200);
  Wire.begin();
  const uint8_t hello[] = {'P', 'R', 'C'};
  Serial.println(pneumarc::crc16(hello, sizeof(hello)), HEX);
}

void loop() {}
