"""Serve this machine's local pip sources on loopback for the length of a ``docker build``.

A build runs pip inside a container, where the host's pip configuration, its CA bundle and its local
wheel folders / file indexes do not exist. This script reads the host's effective configuration
(``pip config list``), serves every *local* find-links folder and file index over
``http://127.0.0.1:PORT`` (read-only, nothing else on the disk), and writes a pip.conf that points at
them (remote URLs kept as they are, the CA bundle at ``/run/secrets/ca.crt``). ``docker/build.sh``
hands that file and the CA bundle to the build as BuildKit secrets (``--secret id=pip.conf``,
``--secret id=ca.crt``): they never enter the build context, an image layer or the build cache key.

    python scripts/image_pip_server.py --pip .venv/bin/pip --out DIR   # runs until SIGTERM

writes DIR/pip.conf, DIR/ca.crt (a copy of the configured bundle, when there is one) and DIR/ready.
"""

from __future__ import annotations

import argparse
import ast
import functools
import os
import shutil
import signal
import subprocess
import sys
import urllib.parse
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

# pip.conf keys that name package sources (space-separated lists) and the ones copied verbatim
SOURCE_KEYS = ("index-url", "extra-index-url", "find-links")
COPIED_KEYS = ("default-timeout", "retries", "prefer-binary", "only-binary")
SECRET_CA = "/run/secrets/ca.crt"


def effective_config(pip: str) -> dict[str, str]:
    """``pip config list`` merged: environment variables (``:env:``) over the ``[global]`` section."""
    out = subprocess.run([pip, "config", "list"], capture_output=True, text=True, check=True).stdout
    merged: dict[str, dict[str, str]] = {"global": {}, ":env:": {}}
    for line in out.splitlines():
        name, _, raw = line.partition("=")
        section, _, key = name.rpartition(".")
        if section in merged and raw:
            merged[section][key] = ast.literal_eval(raw)
    return {**merged["global"], **merged[":env:"]}


def local_dir(source: str) -> Path | None:
    """The folder behind a file:// URL or a plain path; None for remote URLs."""
    if source.startswith("file://"):
        return Path(urllib.parse.unquote(urllib.parse.urlparse(source).path))
    if "://" not in source:
        return Path(source)
    return None


class Handler(SimpleHTTPRequestHandler):
    """GET/HEAD of files below the allowed roots only; URL path = absolute file-system path."""

    roots: tuple[Path, ...] = ()

    def translate_path(self, path: str) -> str:
        fs = Path(urllib.parse.unquote(urllib.parse.urlparse(path).path)).resolve()
        if any(fs == root or root in fs.parents for root in self.roots):
            return str(fs)
        return "/nonexistent"  # 404

    def log_message(self, format: str, *args: object) -> None:
        pass


def _stop(*_: object) -> None:
    raise KeyboardInterrupt


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pip", default="pip", help="the pip whose configuration the build should use")
    parser.add_argument("--out", type=Path, required=True, help="folder for pip.conf, ca.crt and ready")
    args = parser.parse_args()
    config = effective_config(args.pip)

    roots: list[Path] = []
    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory="/"))
    base = f"http://127.0.0.1:{server.server_address[1]}"
    lines = ["[global]"]
    for key in SOURCE_KEYS:
        values = []
        for source in config.get(key, "").split():
            folder = local_dir(source)
            if folder is None:
                values.append(source)
            elif folder.is_dir():
                # an index's pages link to ../../files/...: serve the index's parent; a find-links folder alone
                roots.append((folder.parent if key != "find-links" else folder).resolve())
                values.append(base + urllib.parse.quote(str(folder.resolve())) + "/")
        if values:
            lines.append(f"{key} = {' '.join(values)}")
    for key in COPIED_KEYS:
        if key in config:
            lines.append(f"{key} = {config[key]}")
    args.out.mkdir(parents=True, exist_ok=True)
    cert = config.get("cert") or os.environ.get("SSL_CERT_FILE", "")
    if cert and Path(cert).is_file():
        shutil.copyfile(cert, args.out / "ca.crt")
        lines.append(f"cert = {SECRET_CA}")
    (args.out / "pip.conf").write_text("\n".join(lines) + "\n")
    Handler.roots = tuple(roots)

    signal.signal(signal.SIGTERM, _stop)
    (args.out / "ready").write_text(base + "\n")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
