"""``egm-sim --netft`` as a separate real-time process, read by egm-dmp's ``NetFtClient``."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from egm_peer import EgmPeer
from processes import Process, egm_sim, free_udp_port

from egm_dmp.dmp.quaternion import to_matrix
from egm_dmp.sensors.netft import NetFtClient

MOUNT = (0.0, 0.0, 0.03, math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
MASS, COM = 0.5, np.array([0.0, 0.01, 0.04])
BIAS = np.array([1.0, -2.0, 3.0, 0.1, -0.2, 0.3])


@pytest.mark.e2e
def test_netft_process_streams_weight_and_bias_honours_bias_and_the_stop_fault() -> None:
    peer = EgmPeer()  # only to read the pose: it never answers, so the arm just holds
    port = free_udp_port()
    sim = Process(
        egm_sim(
            "--sensor", f"127.0.0.1:{peer.address[1]}", "--seconds", "4",
            "--netft", f"127.0.0.1:{port}", "--counts-per-force", "1e6",
            "--counts-per-torque", "1e6", "--sensor-pose", ",".join(map(str, MOUNT)),
            "--tool-mass", str(MASS), "--tool-com", ",".join(map(str, COM)),
            "--sensor-bias", ",".join(map(str, BIAS)),
            "--netft-stop-at", "2.5", "--netft-resume-at", "3.0",
        )
    )  # fmt: skip
    client = NetFtClient(
        "127.0.0.1", port=port, bind="127.0.0.1", counts_per_force=1e6, counts_per_torque=1e6
    )
    try:
        first = peer.receive(20.0)
        assert first is not None
        o = first.feedBack.cartesian.orient
        r_bs = to_matrix(np.array([o.u0, o.u1, o.u2, o.u3])) @ to_matrix(np.array(MOUNT[3:]))
        client.start()
        t0 = time.monotonic()
        arrivals: list[float] = []
        readings: list[tuple[float, np.ndarray]] = []
        biased, t_bias = False, math.inf
        last = None
        while (now := time.monotonic() - t0) < 3.5 and sim.popen.poll() is None:
            client.poll(now)
            sample = client.latest(now)
            if sample is not None and sample is not last:
                last = sample
                arrivals.append(now)
                readings.append((now, sample.wrench.copy()))
                if not biased and len(readings) >= 200:
                    weight = r_bs.T @ np.array([0.0, 0.0, -9.81 * MASS])
                    expected = np.concatenate((weight, np.cross(COM, weight))) + BIAS
                    # The arm sags a little under the tool before the servo's integral acts.
                    np.testing.assert_allclose(sample.wrench, expected, atol=2e-3)
                    client.request_bias()
                    biased = True
                    t_bias = now
            time.sleep(0.0002)
        assert sim.finish(timeout=20.0) == 0, sim.stderr_lines
    finally:
        client.close()
        peer.close()
        sim.kill()
    assert biased
    after = [w for t, w in readings if t > t_bias + 0.1]
    assert after and np.max(np.abs(after[-1])) < 1e-3, "zeroed by the bias request"
    gaps = np.diff(arrivals)
    assert gaps.max() > 0.3, "the sensor went silent at 2.5 s"
    assert client.counters["start_requests"] >= 2, "and the client had to start it again"
    assert "netft right: records" in sim.stdout and "biases 1" in sim.stdout
    streaming = gaps[gaps < 0.1]
    print(
        f"\nRDT records seen by a client polling every 0.2 ms: {len(arrivals)}, "
        f"inter-arrival median {np.median(streaming) * 1e3:.2f} ms, "
        f"90th percentile {np.percentile(streaming, 90) * 1e3:.2f} ms"
    )
