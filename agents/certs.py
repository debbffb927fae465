"""Per-member TLS certificates of the hardened profile: a per-run certificate authority and one
certificate per member (``world``, ``agent<i>``: the common name is the member's role), made
with the ``openssl`` command-line tool (no Python dependency added).

A folder made by :func:`generate` holds ``ca.pem`` (the CA's certificate; its private key is
deleted once the members are signed, so nobody can sign another member later) and, per role,
``<role>.pem`` and ``<role>.key`` (mode 600). A member needs ``ca.pem`` and its own pair only.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

DAYS = 2  # a run's certificates need not outlive it by much


class CertError(ValueError):
    """Certificates that cannot be made or used (one line for the user)."""


def roles(n_agents: int) -> list[str]:
    """The roles of a swarm of ``n_agents``, the certificates' common names: the world, the
    agents, the read-only observer (``lmswarm watch``) and ``lmswarm swarm``'s launcher (it
    tells the world when an agent's process exits)."""
    return ["world", *(f"agent{i}" for i in range(n_agents)), "watch", "launcher"]


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("--hardened needs the openssl command to make the run's certificates")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["failed"])[-1]
        raise CertError(f"openssl {args[0]}: {last}")


def _key(cwd: Path, name: str) -> None:
    fd = os.open(cwd / name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.close(fd)  # created private before openssl writes the key into it
    _openssl(
        "genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", name, cwd=cwd
    )


def generate(folder: str | Path, members: Sequence[str]) -> Path:
    """A fresh CA in ``folder`` (created, mode 700) and a certificate signed by it per member."""
    d = Path(folder)
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    _key(d, "ca.key")
    _openssl(
        "req",
        "-x509",
        "-new",
        "-key",
        "ca.key",
        "-subj",
        "/CN=lmswarm run CA",
        "-days",
        str(DAYS),
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        "-out",
        "ca.pem",
        cwd=d,
    )
    ext = d / "member.ext"
    ext.write_text(
        "basicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
        "subjectAltName=DNS:lmswarm-member\n"
    )
    for role in members:
        _key(d, f"{role}.key")
        _openssl(
            "req",
            "-new",
            "-key",
            f"{role}.key",
            "-subj",
            f"/CN={role}",
            "-out",
            f"{role}.csr",
            cwd=d,
        )
        _openssl(
            "x509",
            "-req",
            "-in",
            f"{role}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-days",
            str(DAYS),
            "-extfile",
            ext.name,
            "-out",
            f"{role}.pem",
            cwd=d,
        )
        (d / f"{role}.csr").unlink()
    for leftover in ("ca.key", "ca.srl", ext.name):
        (d / leftover).unlink(missing_ok=True)
    return d


def paths(folder: str | Path, role: str) -> tuple[Path, Path, Path]:
    """(CA certificate, ``role``'s certificate, its key) in ``folder``, or CertError."""
    d = Path(folder)
    out = (d / "ca.pem", d / f"{role}.pem", d / f"{role}.key")
    for p in out:
        if not p.is_file():
            raise CertError(f"the certificate folder {d} has no {p.name}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.certs DIR N``: a CA and the certificates of a swarm of N agents, for
    ``lmswarm world/agent/watch --hardened --tls-dir DIR`` across machines (give each machine
    ``ca.pem`` and its own member's pair only)."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or not args[1].isdigit() or not 1 <= int(args[1]) <= 256:
        print("usage: python -m agents.certs DIR N_AGENTS (1..256)", file=sys.stderr)
        return 2
    try:
        d = generate(args[0], roles(int(args[1])))
    except (CertError, OSError) as e:
        print(f"agents.certs: {e}", file=sys.stderr)
        return 2
    print(f"wrote the certificates of {', '.join(roles(int(args[1])))} to {d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
