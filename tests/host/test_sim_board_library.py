"""The native board loaded in the rig's process (libboard_native.so) is the native board process.

The rig runs the native backend from the library; ``build/sim/board_native`` is the same
``Board`` behind pipes, which tests/sim/test_board_native.py drives through the protocol. Here
both get the same messages (host frames, faults, a reset, changing ADC inputs) and must answer
with the same bytes, and the library's own error paths are checked.
"""

from __future__ import annotations

import ctypes.util
import shutil
from pathlib import Path

import pytest

from pneumarc import wire
from pneumarc.sim.board import FAULT_ADC_STUCK, FAULT_EXTRA_DEVICE, FAULT_NACK, FAULT_RESET, BoardError, BoardProcess
from pneumarc.sim.board_library import LibraryBoard, is_library, open_board


@pytest.fixture()
def process(native: list[str]) -> list[str]:
    exe = Path(native[0]).with_name("board_native")
    if not exe.exists():
        pytest.skip(f"{exe} is not built (make -C sim native)")
    return [str(exe)]


def _drive(board: BoardProcess, steps: int = 900) -> list:
    """A session of host traffic and faults; every step's result."""
    start = wire.encode_frame(
        "start_waveform", 0, 0, {"waveform": "circular", "pmax_mpsi": 10_000, "duration_ms": 0, "period_ms": 2_000}
    )
    ping = wire.encode_frame("ping", 1, 0, {})
    # Three channels back to back (the EEPROM takes 3.4 ms a byte: some are refused storage_busy),
    # the rest one by one (commit refuses while a channel was never written), a commit, a read, and
    # an erase after the reset.
    calibration = {
        **{
            104 + 5 * k: wire.encode_frame(
                "set_calibration", 30 + ch, 0, {"channel": ch, "offset_mcounts": 0, "gain_npsi_per_count": 0}
            )
            for k, ch in enumerate((2, 3, 4, 5, 6))
        },
        135: wire.encode_frame("set_calibration", 35, 0, {"channel": 7, "offset_mcounts": 0, "gain_npsi_per_count": 0}),
        100: b"".join(
            wire.encode_frame(
                "set_calibration", 10 + ch, 0, {"channel": ch, "offset_mcounts": -5 * ch, "gain_npsi_per_count": 7 + ch}
            )
            for ch in range(3)
        ),
        130: wire.encode_frame("set_calibration", 20, 0, {"channel": 1, "offset_mcounts": 9, "gain_npsi_per_count": 1}),
        150: wire.encode_frame("commit_calibration", 21, 0, {"serial": 3, "unix_s": 1_700_000_000}),
        200: wire.encode_frame("get_calibration", 22, 0, {"channel": 1}),
        700: wire.encode_frame("erase_calibration", 23, 0, {}),
    }
    results = []
    for i in range(steps):
        if i in calibration:
            board.queue_rx(calibration[i])
        if i == 5:
            board.queue_rx(start)
        if i % 30 == 29:
            board.queue_rx(ping)
        if i == 300:
            board.queue_fault(FAULT_NACK, 0x49, 1)
        if i == 400:
            board.queue_fault(FAULT_NACK, 0x49, 0)
            board.queue_fault(FAULT_ADC_STUCK, 0x48, 1)
        if i == 450:
            board.queue_fault(FAULT_ADC_STUCK, 0x48, 0)
        if i == 500:
            board.queue_extra_device(0x23)
        if i == 550:
            board.queue_fault(FAULT_EXTRA_DEVICE, 0x31, 1)
            board.queue_extra_device(0x23, present=False)
        if i == 600:
            board.queue_fault(FAULT_RESET)
        if i == 620:
            board.queue_rx(start)
        inputs = [1_000_000 + 2_000 * ((i * (k + 3)) % 97) for k in range(8)]
        results.append(board.step(10_000 if i % 7 else 2_000, inputs))
    return results


def test_the_library_answers_exactly_as_the_process(native: list[str], process: list[str], tmp_path: Path) -> None:
    assert is_library(native) and not is_library(process)
    library_eeprom, process_eeprom = tmp_path / "library.eeprom", tmp_path / "process.eeprom"
    library = open_board(native, eeprom_path=library_eeprom)
    proc = open_board(process, eeprom_path=process_eeprom)
    assert isinstance(library, LibraryBoard) and not isinstance(proc, LibraryBoard)
    try:
        got, want = _drive(library), _drive(proc)
    finally:
        library.close()
        proc.close()
    assert got == want
    # Both wrote the same EEPROM: the committed record, its magic erased again.
    written = process_eeprom.read_bytes()
    assert library_eeprom.read_bytes() == written
    assert len(written) == 4096 and written[:4] == b"\xff\xff\x01\x08" and written[78:] == b"\xff" * (4096 - 78)
    codes = {r.dac_codes for r in want}
    assert len(codes) > 100, "the waveform ran: the DAC codes changed"
    assert sum(len(r.uart) for r in want) > 700 * 25, "about 8 s of telemetry at 100 Hz, 25+ bytes a frame"


def test_the_librarys_default_eeprom_is_beside_it(native: list[str], tmp_path: Path) -> None:
    copy = tmp_path / "libboard_native.so"
    shutil.copyfile(native[0], copy)
    board = LibraryBoard([str(copy)])  # eeprom_path None: the library's default
    try:
        _drive(board, steps=300)  # the record is committed at step 150
    finally:
        board.close()
    written = (tmp_path / "board_native.eeprom").read_bytes()
    assert len(written) == 4096 and written[:4] == b"PC\x01\x08"


def test_after_an_error_the_library_board_is_closed(native: list[str]) -> None:
    board = LibraryBoard(native)
    board._write(b"Z\x00\x00")
    with pytest.raises(BoardError, match="unknown message tag 0x5A"):
        board.finish_step()
    assert not board.running
    with pytest.raises(BoardError, match="is closed"):
        board.step(10_000, [0] * 8)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"P\x24", "truncated message"),
        (b"P\x24\x00\x01", "truncated message payload"),
        (b"R\x01\x10", "length over 1024"),
    ],
)
def test_the_library_refuses_a_malformed_message(native: list[str], data: bytes, message: str) -> None:
    """(The process reads its stdin in whole messages: it says "malformed message on stdin".)"""
    board = LibraryBoard(native)
    board._write(data)
    with pytest.raises(BoardError, match=message):
        board.finish_step()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"Z\x00\x00", "unknown message tag 0x5A"),
        (b"F\x05\x00" + bytes(5), "F: payload must be 6 bytes"),
        (b"F\x06\x00\x09\x00" + bytes(4), "unknown fault kind 9"),
        (b"F\x06\x00\x01\x80" + bytes(4), "F nack: 0x80 is not a 7-bit I2C address"),
        (b"F\x06\x00\x02\x60" + bytes(4), "F adc stuck: no ADS1115 at 0x60"),
        (b"P\x04\x00" + bytes(4), "P: payload must be 36 bytes"),
        (b"F\x06\x00\x04\x80\x01" + bytes(3), "F extra device: 0x80 is not a 7-bit I2C address"),
        (b"F\x06\x00\x04\x62\x01" + bytes(3), "F extra device: 0x62 is one of the rig's own devices"),
        (
            b"".join(b"F\x06\x00\x04" + bytes([a]) + b"\x01" + bytes(3) for a in (0x10, 0x11, 0x12, 0x13)),
            "F extra device: 3 extra devices are on the bus already",
        ),
    ],
)
def test_the_library_refuses_what_the_process_refuses(
    native: list[str], process: list[str], data: bytes, message: str
) -> None:
    for board in (LibraryBoard(native), BoardProcess(process)):
        board._write(data)
        with pytest.raises(BoardError, match=message):
            board.finish_step()
        board.close()


def test_an_eeprom_file_that_cannot_be_used_is_one_error(native: list[str], process: list[str], tmp_path: Path) -> None:
    (tmp_path / "plain").write_text("a file, not a folder")
    unusable = tmp_path / "plain" / "board.eeprom"
    wrong_size = tmp_path / "short.eeprom"
    wrong_size.write_bytes(b"\xff" * 100)
    for path, message in ((unusable, "cannot"), (wrong_size, "100 bytes, but the EEPROM has 4096")):
        for command in (native, process):
            with pytest.raises(BoardError, match=f"EEPROM file {path}: {message}"):
                open_board(command, eeprom_path=path)


def test_a_file_that_is_not_a_board_library_is_one_error(tmp_path: Path) -> None:
    not_elf = tmp_path / "libboard_native.so"
    not_elf.write_text("not a library")
    with pytest.raises(BoardError, match="cannot load libboard_native.so"):
        LibraryBoard([str(not_elf)])
    libm = ctypes.util.find_library("m")  # a library, but not a board
    if libm is None:
        pytest.skip("no libm here to stand for a library that is not a board")
    with pytest.raises(BoardError, match="is not a native board library"):
        LibraryBoard([libm])
