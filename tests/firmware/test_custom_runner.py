"""googletest runner for the offline envs (`test_framework = custom`).

PlatformIO's own googletest runner lists `google/googletest` in EXTRA_LIB_DEPS, which makes
`pio run`/`pio test` fetch it from the registry. Offline we link Debian's libgtest-dev
instead (platforms/native), so this subclass only drops that dependency. The AVR envs use it
too, so that `pio run` there does not fetch the default Unity framework either.
"""

from platformio.test.runners.googletest import GoogletestTestRunner


class CustomTestRunner(GoogletestTestRunner):
    EXTRA_LIB_DEPS = None
