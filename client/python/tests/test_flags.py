"""The Python flag bits agree with the flag table of docs/PROTOCOL.md §7, which
the Rust crates are checked against (`proto/tests/codec.rs`, `tests/tests/contract.rs`)."""

import re
from pathlib import Path

from sideslip.enums import Flags

PROTOCOL = Path(__file__).resolve().parents[3] / "docs" / "PROTOCOL.md"


def documented_flags() -> dict[str, int]:
    text = PROTOCOL.read_text(encoding="utf-8")
    section = text.split("## 7. Estimate flags", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| (\d+) \| (\d+) \| `([A-Z_]+)` \|", section, flags=re.MULTILINE)
    table = {}
    for bit, value, name in rows:
        assert int(value) == 1 << int(bit), f"{name}: value {value} is not bit {bit}"
        table[name] = int(value)
    return table


def test_every_flag_bit_matches_the_protocol_table() -> None:
    documented = documented_flags()
    ours = {flag.name: flag.value for flag in Flags}
    assert ours == documented
