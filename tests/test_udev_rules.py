"""udev/99-politof.rules: every rule line is valid udev syntax (a small parser: udevadm's own
check needs a running udev), the USB ids are the code's, and tools/install_udev.sh installs
the file."""
import os
import re
import subprocess
from pathlib import Path

import pytest

from politof_node.devices import stage, usb_protocol
from politof_node.devices.emulators.stage_emulator import DEFAULT_SERIAL

ROOT = Path(__file__).resolve().parents[1]
RULES = ROOT / "udev" / "99-politof.rules"

#: udev keys this parser knows: match keys (==, !=) and assignment keys (=, +=, -=, :=)
MATCH_KEYS = {"ACTION", "SUBSYSTEM", "SUBSYSTEMS", "KERNEL", "KERNELS", "DRIVER", "DRIVERS",
              "ATTR", "ATTRS", "ENV", "TAG", "TAGS", "DEVPATH"}
ASSIGN_KEYS = {"MODE", "GROUP", "OWNER", "SYMLINK", "TAG", "ENV", "RUN", "NAME"}
KEYS_WITH_ATTRIBUTE = {"ATTR", "ATTRS", "ENV"}
_TOKEN = re.compile(r'\s*([A-Z_]+)(?:\{([A-Za-z0-9_.:/-]+)\})?\s*(==|!=|\+=|-=|:=|=)\s*'
                    r'"([^"]*)"\s*')
#: udev's substitutions (udev(7)): $env{KEY} / %E{KEY}, $attr{file} / %s{file}, the
#: named ones and their one-letter forms, $$ and %%
_SUBST = re.compile(r'(?:\$env|\$attr|%E|%s)\{[A-Za-z0-9_]+\}'
                    r'|\$(?:kernel|number|devpath|id|driver|major|minor|result|parent|name'
                    r'|links|root|sys|devnode)(?![A-Za-z{])|%[knpbdMmcPNrS]|\$\$|%%')


def parse_rules(text):
    """[(line number, [(key, attribute, operator, value), ...])] of the rule lines; raises
    ValueError naming the line of anything that is not a valid rule."""
    rules = []
    for no, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pos, tokens = 0, []
        while pos < len(line):
            m = _TOKEN.match(line, pos)
            if m is None:
                raise ValueError(f"line {no}: cannot parse at column {pos + 1}: {line[pos:]!r}")
            key, attr, op, value = m.groups()
            assign = op != "==" and op != "!="
            if key not in (ASSIGN_KEYS if assign else MATCH_KEYS):
                raise ValueError(f"line {no}: {key} {op} is not a udev "
                                 f"{'assignment' if assign else 'match'}")
            if (attr is not None) != (key in KEYS_WITH_ATTRIBUTE):
                raise ValueError(f"line {no}: {key} {'needs' if attr is None else 'takes no'} "
                                 "{attribute}")
            if key == "MODE" and not re.fullmatch(r"0[0-7]{3}", value):
                raise ValueError(f"line {no}: MODE {value!r} is not an octal mode")
            if "$" in value or "%" in value:
                rest = _SUBST.sub("", value)
                if "$" in rest or "%" in rest:
                    raise ValueError(f"line {no}: unknown substitution in {value!r}")
            tokens.append((key, attr, op, value))
            pos = m.end()
            if pos < len(line):
                if line[pos] != ",":
                    raise ValueError(f"line {no}: expected ',' at column {pos + 1}")
                pos += 1
        if not any(op in ("==", "!=") for _, _, op, _ in tokens):
            raise ValueError(f"line {no}: a rule without a match applies to every device")
        if not any(op not in ("==", "!=") for _, _, op, _ in tokens):
            raise ValueError(f"line {no}: a rule without an assignment does nothing")
        rules.append((no, tokens))
    return rules


def _ids(tokens):
    d = {(k, a): v for k, a, op, v in tokens if op == "=="}
    return d.get(("ATTRS", "idVendor")) or d.get(("ATTR", "idVendor")), \
        d.get(("ATTRS", "idProduct")) or d.get(("ATTR", "idProduct"))


def _assigned(tokens, key):
    return [v for k, _, op, v in tokens if k == key and op in ("=", "+=", ":=")]


@pytest.mark.parametrize("bad", [
    'SUBSYSTEM=="tty", MODE="0660"x',
    'SUBSYSTEM=="tty" MODE="0660"',
    'SUBSYSTEM=="tty", MODE=="0660"',
    'SUBSYSTEM=="tty", ATTRS=="0403", MODE="0660"',
    'SUBSYSTEM=="tty", MODE="660"',
    'SUBSYSTEM=="tty", SYMLINK+="x_$attrs{serial}"',
    'MODE="0660"',
    'SUBSYSTEM=="tty", ATTRS{idVendor}=="0403"',
    'SUBSYSTEM="tty", MODE="0660"',
])
def test_the_parser_refuses_bad_rules(bad):
    with pytest.raises(ValueError):
        parse_rules(bad)


def test_every_rule_line_parses():
    rules = parse_rules(RULES.read_text())
    assert len(rules) == 3


def test_stage_rules_match_the_code_and_name_the_port():
    rules = parse_rules(RULES.read_text())
    want = (f"{stage.USB_VENDOR_ID:04x}", f"{stage.USB_PRODUCT_ID:04x}")
    assert want == ("0403", "faf0")
    ours = [t for _, t in rules if _ids(t) == want]
    assert ours and all(("SUBSYSTEM", None, "==", "tty") in t for t in ours)
    assert any(_assigned(t, "GROUP") == ["dialout"] and _assigned(t, "MODE") == ["0660"]
               for t in ours)
    links = [v for t in ours for v in _assigned(t, "SYMLINK")]
    assert "politof_stage" in links
    # the link is for K10CR1 units only (serial numbers 55..., as the emulator's)
    assert str(DEFAULT_SERIAL).startswith("55")
    assert any(("ENV", "ID_SERIAL_SHORT", "==", "55*") in t for t in ours
               if "politof_stage" in _assigned(t, "SYMLINK"))


def test_bridge_rule_matches_the_code_and_gives_group_access():
    rules = parse_rules(RULES.read_text())
    want = (f"{usb_protocol.VENDOR_ID:04x}", f"{usb_protocol.PRODUCT_ID:04x}")
    ours = [t for _, t in rules if _ids(t) == want]
    assert len(ours) == 1
    t = ours[0]
    assert ("SUBSYSTEM", None, "==", "usb") in t and ("ENV", "DEVTYPE", "==", "usb_device") in t
    assert _assigned(t, "GROUP") == ["plugdev"] and _assigned(t, "MODE") == ["0660"]
    assert "politof_sensor" in _assigned(t, "SYMLINK")


def test_every_rule_is_for_one_of_our_devices():
    ids = {(f"{stage.USB_VENDOR_ID:04x}", f"{stage.USB_PRODUCT_ID:04x}"),
           (f"{usb_protocol.VENDOR_ID:04x}", f"{usb_protocol.PRODUCT_ID:04x}")}
    assert {_ids(t) for _, t in parse_rules(RULES.read_text())} == ids


def test_install_script_copies_the_rules(tmp_path):
    dest = tmp_path / "rules.d"
    env = dict(os.environ, POLITOF_UDEV_DIR=str(dest))
    r = subprocess.run(["bash", str(ROOT / "tools" / "install_udev.sh")], env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    installed = dest / "99-politof.rules"
    assert installed.read_bytes() == RULES.read_bytes()
    assert oct(installed.stat().st_mode & 0o777) == "0o644"
    assert "installed" in r.stderr
