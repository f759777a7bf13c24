"""Firmware tooling: `legnet codegen c --out DIR` (the protocol as a C header for slave firmware), `legnet provision`
(a unit's EEPROM image, board.h's two-copy record, as Intel HEX for avrdude) and `legnet flash` (the firmware, and a
provisioned identity, through an Uno's bootloader with avrdude)."""
from __future__ import annotations

from pathlib import Path

from legnet.cli.verbs import verb_help
from legnet.config import ConfigError


def cmd_codegen(args) -> int:
    from protocol.c_header import HEADER_NAME, render_c_header

    from legnet.cli.common import config_from_args
    from legnet.files import write_atomically

    cfg = config_from_args(args)
    out = Path(args.out)
    if not out.is_dir():
        raise ConfigError(f"--out {args.out}: not a directory")
    text = render_c_header(cfg.protocol)
    target = out / HEADER_NAME
    try:
        write_atomically(target, lambda f: f.write(text))  # never a half-written header
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: {target}: {exc.strerror or exc}") from None
    if getattr(args, "json", False):
        from legnet.cli.output import emit

        emit({"language": args.language, "header": str(target), "bytes": len(text.encode())}, True)
    else:
        print(target)
    return 0


def intel_hex(data: bytes, base: int = 0) -> str:
    """Intel HEX, 16 data bytes a record, then the end-of-file record (what avrdude -U eeprom:w:FILE:i reads)."""
    lines = []
    for off in range(0, len(data), 16):
        chunk = data[off : off + 16]
        addr = base + off
        rec = bytes([len(chunk), addr >> 8 & 0xFF, addr & 0xFF, 0]) + chunk
        lines.append(":" + rec.hex().upper() + f"{-sum(rec) & 0xFF:02X}")
    return "\n".join(lines + [":00000001FF"]) + "\n"


def cmd_provision(args) -> int:
    from legnet.boards.avr import eeprom_image

    if not 0 <= args.address < 15:
        raise ConfigError(f"--address {args.address}: a unit address is 0..14 (SPEC 6.2)")
    if not 0 <= args.network_id <= 4095:
        raise ConfigError(f"--network-id {args.network_id}: must be 0..4095 (SPEC 4.5)")
    if not -32768 <= args.factory_offset <= 32767:
        raise ConfigError(f"--factory-offset {args.factory_offset}: a signed Q12.4 count, -32768..32767")
    cal = [0] * 16
    for item in args.cal or []:
        k, _, v = item.partition("=")
        try:
            i, value = int(k), int(v, 0)
        except ValueError:
            raise ConfigError(f"--cal {item}: N=VALUE, N 0..15, VALUE 0..65535") from None
        if not (0 <= i < 16 and 0 <= value <= 0xFFFF):
            raise ConfigError(f"--cal {item}: N=VALUE, N 0..15, VALUE 0..65535")
        cal[i] = value
    image = eeprom_image(args.address, args.calibrated, args.factory_offset, args.network_id, cal)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ConfigError(f"--out {args.out}: no such directory {str(out.parent)!r}")
    from legnet.files import write_atomically

    try:
        write_atomically(out, lambda f: f.write(intel_hex(image)))
    except OSError as exc:
        raise ConfigError(f"--out {args.out}: {exc.strerror or exc}") from None
    from legnet.cli.output import emit

    emit({"out": str(out), "bytes": len(image), "address": args.address, "network_id": args.network_id,
          "calibrated": args.calibrated, "factory_offset": args.factory_offset, "cal": cal}, args.json,
         lambda: print(f"{out}: {len(image)} bytes of EEPROM, unit {args.address} on network {args.network_id}"
                       f"{', calibrated' if args.calibrated else ''}; write it with legnet flash --port DEV --provision {out}"
                       f" (or avrdude -U eeprom:w:{out}:i with an ISP programmer; docs/hil.md)"))
    return 0


def cmd_flash(args) -> int:
    from legnet.boards import flash

    if not 1200 <= args.baud <= 2_000_000:
        raise ConfigError(f"--baud {args.baud}: 1200..2000000 (an Uno's Optiboot: 115200)")
    if not 1 <= args.attempts <= 100:
        raise ConfigError(f"--attempts {args.attempts}: 1..100")
    flash.preflight(args.port)
    if args.hex:
        try:
            text = Path(args.hex).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"--hex {args.hex}: {getattr(exc, 'strerror', None) or 'not a text file'}") from None
        firmware, what = flash.read_intel_hex(text, f"--hex {args.hex}"), Path(args.hex).name
    else:
        from legnet.boards.avr import ToolchainMissing, build

        try:
            elf = build().firmware
        except (ToolchainMissing, RuntimeError) as exc:
            raise ConfigError(f"flash: the slave firmware: {exc} (or give --hex FILE)") from None
        firmware, what = flash.firmware_image(elf), elf.name
    record = None
    if args.provision:
        try:
            text = Path(args.provision).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"--provision {args.provision}: {getattr(exc, 'strerror', None) or 'not a text file'}") from None
        record = flash.identity_record(text, f"--provision {args.provision}")
    image = flash.flash_image(firmware, record, f"--hex {args.hex}" if args.hex else what)
    res = flash.avrdude(args.port, image, args.baud, args.attempts)
    res.update(firmware=what, provision=None)
    if record is not None:
        res["provision"] = {"file": args.provision, "address": record[2], "network_id": record[6] | record[7] << 8,
                            "at": f"0x{flash.PROVISION_FLASH:04x}"}
    from legnet.cli.output import emit

    ident = (f" + unit {record[2]} on network {record[6] | record[7] << 8} at 0x{flash.PROVISION_FLASH:04x}"
             if record is not None else "")
    emit(res, args.json, lambda: print(f"{args.port}: {res['bytes']} bytes of flash ({what}{ident}) written through the "
                                        f"bootloader and verified, {res['seconds']:.1f} s"))
    return 0


def register(sub) -> None:
    codegen = sub.add_parser("codegen", help=verb_help("codegen"))
    codegen.add_argument("language", choices=["c"], help="c: legnet_protocol.h for slave firmware")
    codegen.add_argument("--out", required=True, metavar="DIR", help="folder to write legnet_protocol.h into")
    codegen.add_argument("--config", metavar="FILE", help="protocol parameters from this TOML file (default: SPEC defaults)")
    codegen.add_argument("--json", action="store_true", help="print one JSON object")
    codegen.set_defaults(func=cmd_codegen, clock=None, ber=None, seed=None, duration=None, status_interval=None)

    prov = sub.add_parser("provision", help=verb_help("provision"))
    prov.add_argument("--address", type=int, required=True, metavar="A", help="unit address 0..14 (its power-up SLOT)")
    prov.add_argument("--network-id", type=int, default=0, metavar="N", help="the network, 0..4095 (SPEC 4.5; default 0)")
    prov.add_argument("--calibrated", action="store_true", help="CALIBRATED = 1 (samples are sent, not NOT_CALIBRATED)")
    prov.add_argument("--factory-offset", type=int, default=0, metavar="Q4",
                      help="ADC_OFFSET at power-up, signed Q12.4 counts (default 0)")
    prov.add_argument("--cal", action="append", metavar="N=VALUE", help="CAL_N (0..15) = VALUE (repeatable)")
    prov.add_argument("--out", required=True, metavar="FILE.hex", help="the EEPROM image as Intel HEX")
    prov.add_argument("--json", action="store_true", help="print one JSON object")
    prov.set_defaults(func=cmd_provision)

    fl = sub.add_parser("flash", help=verb_help("flash"))
    fl.add_argument("--port", required=True, metavar="DEV", help="the Uno's serial port (e.g. /dev/ttyACM0)")
    fl.add_argument("--hex", metavar="FILE.hex", help="the firmware as Intel HEX (default: the slave firmware, built)")
    fl.add_argument("--provision", metavar="FILE.hex",
                    help="a legnet provision image: its identity record goes into flash, taken into EEPROM at boot")
    fl.add_argument("--baud", type=int, default=115200, metavar="N", help="the bootloader's baud rate (default 115200)")
    fl.add_argument("--attempts", type=int, default=10, metavar="N",
                    help="tries to reach the bootloader, a reset before each (avrdude's -x attempts; default 10)")
    fl.add_argument("--json", action="store_true", help="print one JSON object")
    fl.set_defaults(func=cmd_flash)
