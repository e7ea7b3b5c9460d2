"""`roverd token [--rotate] [--state-dir DIR]`: show (or replace) the phone pairing token."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from roverd.app.config import DEFAULT_CONFIG, load_config
from roverd.app.pairing import load_or_create_token, pairing_url, show_pairing, token_path


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `token`."""
    parser = sub.add_parser(
        "token",
        help="show the phone pairing URL and QR code (--rotate makes a new token)",
        description="Print the URL (with its pairing token) that a phone opens to drive the "
        "rover, and its QR code. --rotate replaces the token: every paired phone must pair "
        "again; restart a running roverd for it to take effect.",
    )
    parser.add_argument("--rotate", action="store_true", help="replace the token with a new one")
    parser.add_argument("--state-dir", default=None, help="state directory (default: config)")
    parser.add_argument("--config", default=str(DEFAULT_CONFIG), help="configuration file")
    parser.add_argument("--no-qr", action="store_true", help="print the URL only")
    parser.set_defaults(func=run_token)


def state_dir_from(args_dir: str | None, config_dir: str) -> Path:
    """--state-dir, else [state] dir, else the default state directory."""
    if args_dir:
        return Path(args_dir).expanduser()
    if config_dir:
        return Path(config_dir).expanduser()
    from roverd.app.persistence import default_state_dir

    return default_state_dir()


def run_token(args: argparse.Namespace) -> int:
    """Print the pairing URL and QR code; exit 0."""
    config = load_config(args.config)
    state_dir = state_dir_from(args.state_dir, config.state.dir)
    token = load_or_create_token(state_dir, rotate=args.rotate)
    if args.rotate:
        print(f"new pairing token written to {token_path(state_dir)}; restart roverd to use it")
    url = pairing_url(config.remote.host, config.remote.port, token)
    show_pairing(url, sys.stdout, qr=not args.no_qr)
    return 0
