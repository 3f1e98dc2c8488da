"""How soon a replica added under a DNS name gets calls, per server max connection age.

Two probe-color encoders on 127.0.0.2 and 127.0.0.3 (same port) behind one name served by a local DNS
server (tests/dns.py); one client calls continuously through ``dns://127.0.0.1:P/NAME:PORT``. At t=0
the second address joins the name; the figure is the time until the new replica answers its first
call. Without a maximum connection age gRPC re-resolves only when a connection breaks, so the new
replica would get nothing (printed as "never" after the time limit).

    python bench/discovery.py [--ages 2,5,10,20] [--limit 60]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("GRPC_DNS_RESOLVER", "ares")  # custom DNS server authority needs c-ares
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ovsg.common import grpc_util  # noqa: E402
from ovsg.common.encoder_client import EncoderClient  # noqa: E402
from ovsg.encoder.server import create_server  # noqa: E402
from ovsg.encoder.service import EncoderService  # noqa: E402
from tests.conftest import free_port  # noqa: E402
from tests.dns import LoopbackDns  # noqa: E402


def delay_until_new_replica_serves(age_s: float | None, limit_s: float) -> float | None:
    options = grpc_util.ServerOptions(max_connection_age_s=age_s)
    old, new = EncoderService("probe-color"), EncoderService("probe-color")
    calls = [0]
    encode = new.encode_images

    def counted(crops: np.ndarray) -> np.ndarray:
        calls[0] += 1
        return encode(crops)

    new.encode_images = counted  # type: ignore[method-assign]
    port = free_port()
    servers = [create_server(old, f"127.0.0.2:{port}", options).start()]
    crops = np.zeros((8, 64, 64, 3), np.uint8)
    try:
        with LoopbackDns("encoder.bench", ["127.0.0.2"], port=free_port()) as dns:
            with EncoderClient(dns.target(port), timeout_s=30, crops_per_request=4) as client:
                client.encode_images(crops)
                servers.append(create_server(new, f"127.0.0.3:{port}", options).start())
                dns.set(["127.0.0.2", "127.0.0.3"])
                start = time.monotonic()
                while time.monotonic() - start < limit_s:
                    client.encode_images(crops)
                    if calls[0]:
                        return time.monotonic() - start
                    time.sleep(0.02)
        return None
    finally:
        for server in servers:
            server.stop(0)
        old.close()
        new.close()


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ages", default="none,2,5,10,20", help="max connection ages in s ('none': unset)")
    parser.add_argument("--limit", type=float, default=60.0, help="give up after this many seconds")
    args = parser.parse_args()
    print("max_connection_age_s  first call on the added replica after")
    for text in args.ages.split(","):
        age = None if text.strip() == "none" else float(text)
        delay = delay_until_new_replica_serves(age, args.limit)
        shown = f"{delay:.2f} s" if delay is not None else f"never (within {args.limit:.0f} s)"
        print(f"{text.strip():>20}  {shown}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
