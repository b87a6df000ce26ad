"""Fleet credentials: ``smz-rover fleet-certs``, the checks of ``telemetry.tls`` (every
bad set a one-line config error, exit 2), the generated access-control block (pure) and
``check-config``'s warning about an open fleet."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path
from typing import Any

import pytest
import yaml
from cryptography import x509
from cryptography.x509.oid import NameOID
from hypothesis import given, settings
from hypothesis import strategies as st

from smz_rover.cli import main
from smz_rover.config import AccessControlConfig, TelemetryConfig, parse_config
from smz_rover.telemetry.acl import access_control_block, nested, zenoh_settings
from smz_rover.telemetry.certs import make_fleet_certs
from smz_rover.telemetry.credentials import check_credentials

ROVERS = ["rover1", "rover2"]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet")
    assert main(["fleet-certs", "--out", str(out), "--rovers", ",".join(ROVERS),
                 "--dashboard", "ops", "--router", "router"]) == 0  # fmt: skip
    return out


@pytest.fixture(scope="module")
def other(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("other")
    make_fleet_certs(out, ["rover1"])
    return out


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


# ---- fleet-certs ------------------------------------------------------------------------


def test_fleet_certs_makes_a_ca_and_one_certificate_per_member(fleet: Path) -> None:
    names = {"ca", *ROVERS, "ops", "router"}
    assert {p.name for p in fleet.iterdir()} == {f"{n}.{e}" for n in names for e in ("pem", "key")}
    for p in fleet.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    ca = _cert(fleet / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name in (*ROVERS, "ops", "router"):
        cert = _cert(fleet / f"{name}.pem")
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        cert.verify_directly_issued_by(ca)
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        assert "127.0.0.1" in {str(a) for a in san.get_values_for_type(x509.IPAddress)}
        # The checks the service runs pass on what fleet-certs made (positive control).
        from smz_rover.config import TlsConfig

        tls = TlsConfig(ca=str(fleet / "ca.pem"), cert=str(fleet / f"{name}.pem"),
                        key=str(fleet / f"{name}.key"))  # fmt: skip
        check_credentials(tls, name)


def test_fleet_certs_never_overwrites_without_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Break: drop the fchmod in certs._write_private -> b.key stays 0644 after
    --force (observed)."""
    out = tmp_path / "f"
    assert main(["fleet-certs", "--out", str(out), "--rovers", "a,b"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main(["fleet-certs", "--out", str(out), "--rovers", "b,c"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "b.pem: exists (use --force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # c not made either
    (out / "b.key").chmod(0o644)  # someone loosened it: --force must not keep that mode
    assert main(["fleet-certs", "--out", str(out), "--rovers", "b,c", "--force"]) == 0
    assert stat.S_IMODE((out / "b.key").stat().st_mode) == 0o600
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert after["b.pem"] != before["b.pem"] and after["a.pem"] == before["a.pem"]
    assert after["ca.pem"] == before["ca.pem"] and after["ca.key"] == before["ca.key"]
    _cert(out / "c.pem").verify_directly_issued_by(_cert(out / "ca.pem"))  # the CA reused


def test_fleet_certs_refuses_bad_ids_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for extra in (
        ["--rovers", "a,a"],
        ["--rovers", "a b"],
        ["--rovers", ","],
        ["--rovers", "ca"],
        ["--rovers", "a", "--hosts", ","],
        ["--rovers", "a", "--days", "0"],
        ["--rovers", "a", "--router", "a"],
    ):
        assert main(["fleet-certs", "--out", str(tmp_path / "x"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("smz-rover: error: "), (extra, err)
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())


# ---- bad credential sets: one line, exit 2 -----------------------------------------------


def _config(tmp_path: Path, fleet: Path, *, vehicle_id: str = "rover1", **tls: str) -> Path:
    member = tls.pop("member", vehicle_id)
    doc: dict[str, Any] = {
        "vehicle_id": vehicle_id,
        "telemetry": {
            "enabled": True,
            "mode": "client",
            "connect": ["tcp/127.0.0.1:7447"],
            "tls": {
                "ca": str(fleet / "ca.pem"),
                "cert": str(fleet / f"{member}.pem"),
                "key": str(fleet / f"{member}.key"),
                **tls,
            },
            "access_control": {"rovers": ROVERS, "dashboards": ["ops"], "routers": ["router"]},
        },
        "fleet": {"enabled": True},
    }
    path = tmp_path / "rover.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> None:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("smz-rover: error: "), err
    for needle in needles:
        assert needle in err, err


def test_good_credentials_pass_check_config_without_a_warning(
    tmp_path: Path, fleet: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _config(tmp_path, fleet)
    assert main(["check-config", str(path)]) == 0
    assert capsys.readouterr().err == ""


def test_every_bad_credential_set_is_a_one_line_error(
    tmp_path: Path, fleet: Path, other: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    garbage = tmp_path / "garbage.pem"
    garbage.write_text("not a certificate\n")
    garbage.chmod(0o600)
    readable = tmp_path / "readable.key"
    shutil.copy(fleet / "rover1.key", readable)
    readable.chmod(0o644)
    cases: list[tuple[dict[str, str], tuple[str, ...]]] = [
        ({"ca": str(tmp_path / "nope.pem")}, ("telemetry.tls.ca", "no such file")),
        ({"cert": str(tmp_path / "nope.pem")}, ("telemetry.tls.cert", "no such file")),
        ({"key": str(tmp_path / "nope.key")}, ("telemetry.tls.key", "no such file")),
        ({"key": str(tmp_path)}, ("telemetry.tls.key", "is a directory")),  # unreadable
        ({"key": str(readable)}, ("telemetry.tls.key", "readable by other users", "0644")),
        ({"cert": str(garbage)}, ("telemetry.tls.cert", "not a PEM certificate")),
        ({"ca": str(garbage)}, ("telemetry.tls.ca", "not a PEM certificate")),
        ({"key": str(garbage)}, ("telemetry.tls.key", "not an unencrypted PEM private key")),
        ({"key": str(fleet / "rover2.key")}, ("telemetry.tls.key", "is not the key of")),
        ({"member": "rover2"}, ("telemetry.tls.cert", "common name 'rover2' is not 'rover1'")),
        (
            {"cert": str(other / "rover1.pem"), "key": str(other / "rover1.key")},
            ("telemetry.tls.cert", "not signed by the fleet CA"),
        ),
        ({"ca": str(other / "ca.pem")}, ("telemetry.tls.cert", "not signed by the fleet CA")),
    ]
    for tls, needles in cases:
        path = _config(tmp_path, fleet, **tls)
        _one_line_error(capsys, ["check-config", str(path)], str(path), *needles)
    if os.geteuid() != 0:  # root reads a mode-0000 file: the directory case above stands in
        unreadable = tmp_path / "unreadable.key"
        shutil.copy(fleet / "rover1.key", unreadable)
        unreadable.chmod(0o000)
        path = _config(tmp_path, fleet, key=str(unreadable))
        _one_line_error(capsys, ["check-config", str(path)], "cannot read")


def test_an_expired_or_not_yet_valid_certificate_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import datetime

    now = datetime.datetime.now(datetime.UTC)
    for name, made in (
        ("old", now - datetime.timedelta(days=40)),
        ("new", now + datetime.timedelta(days=40)),
    ):
        out = tmp_path / name
        make_fleet_certs(out, ROVERS, days=30, now=made)
        path = _config(tmp_path, out)
        needle = "expired on" if name == "old" else "not valid before"
        _one_line_error(capsys, ["check-config", str(path)], "telemetry.tls.cert", needle)


def test_smz_rover_run_refuses_bad_credentials_before_starting(
    tmp_path: Path, fleet: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _config(tmp_path, fleet, member="rover2")
    _one_line_error(capsys, ["run", "--config", str(path)], str(path), "common name")


def test_inconsistent_security_settings_are_one_line_errors(
    tmp_path: Path, fleet: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = yaml.safe_load(_config(tmp_path, fleet).read_text())
    cases: list[tuple[dict[str, Any], str]] = [
        ({"telemetry": {"tls": None}}, "telemetry.access_control: needs telemetry.tls"),
        ({"vehicle_id": "rover9"}, "vehicle_id = 'rover9': not among"),
        ({"telemetry": {"access_control": {"rovers": ROVERS}}}, "routers = []"),
        ({"telemetry": {"connect": ["udp/127.0.0.1:7447"]}}, "every endpoint is TLS"),
        (
            {"telemetry": {"access_control": {"rovers": ["rover1", "rover1"]}}},
            "'rover1' is listed twice",
        ),
    ]
    for change, needle in cases:
        doc = json.loads(json.dumps(base))
        for k, v in change.items():
            if isinstance(v, dict):
                doc[k].update(v)
            else:
                doc[k] = v
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(doc))
        _one_line_error(capsys, ["check-config", str(path)], needle)


# ---- check-config warns about an open fleet ---------------------------------------------


def test_check_config_warns_when_the_fleet_has_no_tls_or_access_control(
    tmp_path: Path, fleet: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    open_fleet = tmp_path / "open.yaml"
    open_fleet.write_text(
        yaml.safe_dump({"telemetry": {"enabled": True}, "fleet": {"enabled": True}})
    )
    capsys.readouterr()
    assert main(["check-config", str(open_fleet)]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no mutual TLS and no access control" in err
    # A zenoh file wins over the telemetry settings: it is what is judged.
    secure = yaml.safe_load(_config(tmp_path, fleet).read_text())
    settings_ = zenoh_settings(TelemetryConfig.model_validate(secure["telemetry"]))
    zfile = tmp_path / "zenoh.json5"
    doc: dict[str, Any] = {}
    for key, value in settings_.items():
        node = doc
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    zfile.write_text(json.dumps(doc))
    with_file = tmp_path / "file.yaml"
    with_file.write_text(yaml.safe_dump({
        "telemetry": {"enabled": True, "config_file": str(zfile)}, "fleet": {"enabled": True}
    }))  # fmt: skip
    assert main(["check-config", str(with_file)]) == 0
    assert capsys.readouterr().err == ""
    del doc["access_control"]
    zfile.write_text(json.dumps(doc))
    assert main(["check-config", str(with_file)]) == 0
    err = capsys.readouterr().err
    assert "no access control" in err and "mutual TLS" not in err
    # TLS beside plain TCP (no protocol list: zenoh's default TCP listener too), and
    # an access control that allows by default: an open network all the same.
    # Break: the protocol-list or default_permission test out of
    # credentials._file_security -> no warning (observed).
    secure_doc = json.loads(json.dumps(doc))
    secure_doc["access_control"] = nested(settings_)["access_control"]
    for change, needle in (
        (lambda d: d["transport"]["link"].pop("protocols"), "no mutual TLS"),
        (lambda d: d["transport"]["link"].update(protocols=["tls", "tcp"]), "no mutual TLS"),
        (lambda d: d["access_control"].update(default_permission="allow"), "no access control"),
    ):
        bad = json.loads(json.dumps(secure_doc))
        change(bad)
        zfile.write_text(json.dumps(bad))
        assert main(["check-config", str(with_file)]) == 0
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, (bad, err)
    zfile.write_text(json.dumps(secure_doc))
    assert main(["check-config", str(with_file)]) == 0
    assert capsys.readouterr().err == ""


# ---- the access-control block (pure) -----------------------------------------------------

_ids = st.from_regex(r"[a-z][a-z0-9]{0,6}", fullmatch=True)


@settings(max_examples=50, deadline=None)
@given(st.lists(_ids, min_size=1, max_size=6, unique=True), st.data())
def test_access_control_grants_each_member_only_its_own(rovers: list[str], data: Any) -> None:
    rest = data.draw(st.lists(_ids.filter(lambda i: i not in rovers), max_size=4, unique=True))
    dashboards, routers = rest[: len(rest) // 2], rest[len(rest) // 2 :]
    block = access_control_block(
        AccessControlConfig(rovers=rovers, dashboards=dashboards, routers=routers)
    )
    assert block["enabled"] is True and block["default_permission"] == "deny"
    rules = {r["id"]: r for r in block["rules"]}
    subjects = {s["id"]: s for s in block["subjects"]}
    assert len(rules) == len(block["rules"]) and len(subjects) == len(block["subjects"])
    assert all(r["permission"] == "allow" for r in rules.values())  # deny = not allowed
    granted: dict[str, list[dict[str, Any]]] = {}
    for policy in block["policies"]:
        for sid in policy["subjects"]:
            for name in subjects[sid]["cert_common_names"]:
                granted.setdefault(name, []).extend(rules[r] for r in policy["rules"])
    assert set(granted) == {*rovers, *dashboards, *routers}

    def sends(name: str, message: str) -> set[str]:
        return {
            k
            for r in granted[name]
            if "ingress" in r["flows"] and message in r["messages"]
            for k in r["key_exprs"]
        }

    for rover in rovers:
        assert sends(rover, "put") == {f"smz/{rover}/**"}
        assert sends(rover, "liveliness_token") == {f"smz/{rover}/alive"}
        assert sends(rover, "declare_subscriber") == {"smz/*/telemetry/state"}
        assert sends(rover, "query") == {"smz/*/status"}
        assert sends(rover, "delete") == set()
    for dash in dashboards:
        for message in ("put", "delete", "liveliness_token", "declare_queryable", "reply"):
            assert sends(dash, message) == set(), (dash, message)
        assert sends(dash, "declare_subscriber") == {"smz/**"} == sends(dash, "query")
    for router in routers:
        assert sends(router, "put") == {"**"}


def test_zenoh_settings_make_every_endpoint_tls_and_nothing_else() -> None:
    plain = TelemetryConfig(mode="peer", connect=["tcp/10.0.0.1:7447"])
    assert zenoh_settings(plain) == {
        "mode": "peer",
        "connect/endpoints": ["tcp/10.0.0.1:7447"],
        "scouting/multicast/enabled": False,
    }
    tls = TelemetryConfig.model_validate(
        {
            "mode": "peer",
            "connect": ["tcp/10.0.0.1:7447", "tls/10.0.0.2:7447"],
            "tls": {"ca": "/c", "cert": "/r.pem", "key": "/r.key"},
        }
    )
    s = zenoh_settings(tls)
    assert s["connect/endpoints"] == ["tls/10.0.0.1:7447", "tls/10.0.0.2:7447"]
    assert s["listen/endpoints"] == []  # not zenoh's default plain-TCP peer listener
    assert s["transport/link/protocols"] == ["tls"]
    t = s["transport/link/tls"]
    assert t["enable_mtls"] is True and t["root_ca_certificate"] == "/c"
    assert t["connect_certificate"] == t["listen_certificate"] == "/r.pem"
    assert t["connect_private_key"] == t["listen_private_key"] == "/r.key"
    assert "access_control" not in s


def test_parse_config_accepts_a_secure_fleet(fleet: Path, tmp_path: Path) -> None:
    cfg = parse_config(yaml.safe_load(_config(tmp_path, fleet).read_text()))
    assert cfg.telemetry.tls is not None and cfg.telemetry.access_control is not None


def test_the_systemd_unit_lets_only_the_service_user_read_the_credentials() -> None:
    """docs/fleet.md: the credentials live in /etc/smz-rover/fleet/, owned by the
    service's user (smz-rover), 0700/0600, and check-config, run before the service,
    stops the start (exit 2, no restart) when that user cannot read them. The unit
    must agree: that user, check-config without '+'/'!' (which would run it as root
    and pass what the service itself cannot read), /etc readable (ProtectSystem makes
    it read-only, which is enough), and nothing that hides /etc/smz-rover."""
    repo = Path(__file__).resolve().parents[2]
    unit: dict[str, list[str]] = {}
    for line in (repo / "systemd" / "smz-rover.service").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            key, _, value = line.partition("=")
            unit.setdefault(key.strip(), []).append(value.strip())
    doc = (repo / "docs" / "fleet.md").read_text()
    assert unit["User"] == ["smz-rover"] and unit["Group"] == ["smz-rover"]
    assert "install -d -o smz-rover -g smz-rover -m 0700 /etc/smz-rover/fleet" in doc
    assert "install -o smz-rover -g smz-rover -m 0600" in doc
    (pre,) = unit["ExecStartPre"]
    assert pre.split()[0].endswith("/smz-rover") and pre.split()[1] == "check-config", pre
    assert "2" in unit["RestartPreventExitStatus"][0].split()
    assert unit["ProtectSystem"] == ["strict"]  # /etc read-only, still readable
    for hiding in ("InaccessiblePaths", "TemporaryFileSystem", "BindPaths", "ReadOnlyPaths",
                   "ProtectHome"):  # fmt: skip
        for value in unit.get(hiding, []):
            assert "/etc" not in value, (hiding, value)
    # The same config file for the check and the service.
    (start,) = unit["ExecStart"]
    assert pre.split()[-1] == start.split()[-1] == "/etc/smz-rover/config.yaml"


def test_the_dashboards_bad_credentials_are_one_line_errors(
    tmp_path: Path, fleet: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``smz-rover dashboard --tls-dir/--tls-name``: checked like a rover's, before any
    session or server opens: a missing file, half the options, a key others can read,
    a key that is not the certificate's."""
    loose = tmp_path / "loose"
    shutil.copytree(fleet, loose)
    (loose / "ops.key").chmod(0o644)
    (loose / "router.key").write_bytes((fleet / "rover2.key").read_bytes())
    for argv, needle in (
        (["--tls-dir", str(fleet), "--tls-name", "nobody"], "nobody.pem': no such file"),
        (["--tls-dir", str(fleet)], "--tls-dir and --tls-name: give both"),
        (["--tls-dir", str(loose), "--tls-name", "ops"], "readable by other users"),
        (["--tls-dir", str(loose), "--tls-name", "router"], "is not the key of"),
    ):
        _one_line_error(capsys, ["dashboard", *argv], needle)
