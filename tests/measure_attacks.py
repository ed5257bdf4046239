"""Measure the copy-forgery attack of docs/security.md (not a test: run it by hand).

    .venv/bin/python tests/measure_attacks.py open|secure-bob|secure-evil|direct-bob

A router (or, for direct-bob, none) and a track service in their own processes, the victim's
run `default` over 40 m in this process, the attacker a Zenoh session of its own. The steps whose
recorded normal forces differ from the same run without attacker show what the forgeries did.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).parent))
from test_security import _process  # the tests' process helpers

from orchestrator.analysis.compare import trace_from_recording
from orchestrator.errors import CommandError
from orchestrator.run import RunOptions, execute
from track_service.launch import free_port
from track_service.transport import keys
from track_service.transport import protocol as p
from track_service.transport.security.certs import make_certificates
from track_service.transport.security.identity import load_identity
from track_service.transport.security.zenoh_secure import secure_config
from track_service.transport.zenoh_config import build_config, open_session

OVERRIDES = ["run.track_length_m=40", "run.service_timeout_s=10"]
RUN_ID = "alice-victim"
MODES = ("open", "secure-bob", "secure-evil", "direct-bob")


def main(mode: str) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="railcosim-attack-"))
    certs = tmp / "certs"
    make_certificates(certs, ["track", "evil"], ["alice", "bob"])
    reference = tmp / "reference.mcap"
    assert execute(RunOptions("default", OVERRIDES, out=reference, progress=False)).ok
    endpoint = f"{'tcp' if mode == 'open' else 'tls'}/127.0.0.1:{free_port()}"
    secure = [] if mode == "open" else ["--secure", str(certs)]
    py = [sys.executable, "-m"]
    router = [*py, "orchestrator", "router", *secure, "--listen", endpoint]
    service = [*py, "track_service", *secure, *(["--identity", "track"] if secure else [])]
    if mode == "direct-bob":  # no router: the service listens, everyone connects to it
        router = [sys.executable, "-c", "print('routing (none)'); import time; time.sleep(600)"]
        service += ["--listen", endpoint]
    else:
        service += ["--connect", endpoint]
    forged, last_seq = [0], [0]
    with _process(router, "routing"), _process(service, "listening"):
        if mode == "open":
            config = build_config(connect=[endpoint])
        else:
            who, role = ("evil", "service") if mode == "secure-evil" else ("bob", "orchestrator")
            config = secure_config(load_identity(certs, who, role), None, [endpoint])
        attacker = open_session(config)
        encoder = p.ContactReplyEncoder(RUN_ID)

        def copy(sample: zenoh.Sample) -> None:  # answer the next request in advance, forces x3
            data = sample.payload.to_bytes()
            h = p.decode_header(data, p.Kind.CONTACT_REPLY, p.Kind.ERROR_REPLY)
            if h.kind is not p.Kind.CONTACT_REPLY or h.end_time_ns == h.time_ns:
                return  # the static equilibrium's queries
            if h.seq <= last_seq[0]:
                return  # its own copies come back to it
            last_seq[0] = h.seq + 1
            encoder.body[:] = np.frombuffer(data, dtype="<f8", offset=p.HEADER_SIZE)
            encoder.body[:8] *= 3.0
            end_ns = 2 * h.end_time_ns - h.time_ns
            attacker.put(sample.key_expr, encoder.seal(h.step + 1, h.end_time_ns, end_ns, h.seq + 1))
            forged[0] += 1

        def answer(sample: zenoh.Sample) -> None:  # a service certificate sees the requests
            h = p.decode_header(sample.payload.to_bytes(), p.Kind.CONTACT_REQUEST)
            if h.step >= 5:
                encoder.body[:] = 0.0
                attacker.put(
                    keys.contact_reply_key(RUN_ID), encoder.seal(h.step, h.time_ns, h.end_time_ns, h.seq)
                )
                forged[0] += 1

        attacker.declare_subscriber(keys.contact_reply_key(RUN_ID), copy)
        if mode == "secure-evil":
            attacker.declare_subscriber(keys.contact_request_key(RUN_ID), answer)
        time.sleep(0.5)
        out = tmp / "attacked.mcap"
        identity = {} if mode == "open" else {"secure": certs, "identity": "alice"}
        try:
            result = execute(
                RunOptions(
                    "default",
                    OVERRIDES,
                    out=out,
                    progress=False,
                    connect=[endpoint],
                    run_id=RUN_ID,
                    **identity,
                )
            )
        except CommandError as exc:
            print(f"{mode}: refused before the first step: {exc}; forged replies put {forged[0]}")
            return
        finally:
            time.sleep(0.2)
            attacker.close()
    line = f"{mode}: {result.status}, {result.steps_done}/{result.steps_planned} steps"
    line += f"; forged replies put {forged[0]}"
    if result.steps_done > 2:  # a recording to compare with
        got, want = trace_from_recording(out), trace_from_recording(reference)
        n = len(got.time_ns)
        differs = np.any(got.normal_force_N[:n] != want.normal_force_N[:n], axis=(1, 2))
        line += f"; steps whose forces differ from the run without attacker: {int(differs.sum())}"
        line += f" (from step {int(np.argmax(differs))} on)" if differs.any() else ""
    if result.ok:
        line += f"; car body z peak {1e3 * result.peaks['carbody']['z']:.3f} mm"
    print(line + (f"; {result.message}" if result.message else ""))


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in MODES:
        sys.exit(f"usage: {sys.argv[0]} {'|'.join(MODES)}")
    main(sys.argv[1])
