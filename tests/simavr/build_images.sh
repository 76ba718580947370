# Sourced by the simavr checks (stack_check.sh, reset_to_zero.sh): builds the real Uno and Mega
# images once, with the stock or offline envs, into build/simavr_images (not anyone's .pio/build),
# and sets IMAGES (that folder), UNO and MEGA (the env names: $IMAGES/$UNO/firmware.elf).
# Returns non-zero, with the build log's tail on stderr, when the firmware does not build.
if [ "${PNEUMARC_PIO_ONLINE:-0}" = 1 ]; then
  PIO=(python3 -m platformio) UNO=uno MEGA=megaatmega2560
else
  PIO=(python3 tools/pio_offline.py) UNO=offline_uno MEGA=offline_megaatmega2560
fi
IMAGES=build/simavr_images
mkdir -p "$IMAGES"
build_images() {
  if ! PLATFORMIO_BUILD_DIR="$PWD/$IMAGES" "${PIO[@]}" run -e "$UNO" -e "$MEGA" >"$IMAGES/pio.log" 2>&1; then
    tail -n 20 "$IMAGES/pio.log" >&2
    return 1
  fi
}
