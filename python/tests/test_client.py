"""The service from Python: submit, list, watch (resumed across a restart of the service),
cancel and results, with the token from an argument or MODBOTS_TOKEN, and clear refusals."""

from __future__ import annotations

import os
import socket
import subprocess
import threading

import pytest

import modbots
from conftest import SMALL_RUN, binary

TOKEN = "python-client-token-0123456789"


class Service:
    """`modbots serve` on loopback with one local worker, its log drained."""

    def __init__(self, data, listen="127.0.0.1:0"):
        env = dict(os.environ, MODBOTS_TOKEN=TOKEN)
        self.child = subprocess.Popen(
            [binary("modbots"), "serve", "--listen", listen, "--data", str(data),
             "--local-workers", "1", "--worker-threads", "2"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
        self.log = []
        self.address = None
        for line in self.child.stderr:
            self.log.append(line)
            if line.startswith("modbots: serving experiments on "):
                self.address = line.removeprefix("modbots: serving experiments on ").split(",")[0]
                break
        assert self.address, "".join(self.log)
        threading.Thread(target=lambda: self.log.extend(self.child.stderr), daemon=True).start()

    def kill(self):
        self.child.kill()
        self.child.wait(timeout=30)

    def stop(self):
        self.child.terminate()
        self.child.wait(timeout=60)


@pytest.fixture
def service(tmp_path):
    s = Service(tmp_path / "data")
    yield s
    if s.child.poll() is None:
        s.stop()


def test_submit_watch_results_and_list(service, monkeypatch):
    client = modbots.Client(service.address, token=TOKEN)
    config = SMALL_RUN.format(controller="sine", seed=7)
    id, created = client.submit(config, name="from python")
    assert created
    assert client.submit(config, name="from python") == (id, False)
    events = list(client.watch(id))
    assert events[0]["event"] == "status" and events[0]["id"] == id
    generations = [e for e in events if e["event"] == "generation"]
    assert [g["generation"] for g in generations] == [0, 1, 2, 3]
    assert events[-1]["event"] == "status" and events[-1]["state"] == "finished"
    results = client.results(id)
    assert [g["generation"] for g in results] == [0, 1, 2, 3]
    for ours, watched in zip(results, generations, strict=True):
        assert ours == {k: v for k, v in watched.items() if k != "event"}
    [listed] = [e for e in client.list() if e["id"] == id]
    assert (listed["name"], listed["state"], listed["controller"]) == ("from python", "finished",
                                                                        "sine")
    best = client.best(id)
    assert isinstance(best["genome"], modbots.Genome)
    assert best["fitness"] == results[-1]["best_so_far"]
    # The same run as `modbots run` of the same config (the runs fixture's sine run is seed 7).
    one = client.individual(id, 0, generation=0)
    assert one["genome"] == modbots.Genome.random("sine", seed=7, index=0)
    # The token from MODBOTS_TOKEN.
    monkeypatch.setenv("MODBOTS_TOKEN", TOKEN)
    assert any(e["id"] == id for e in modbots.Client(service.address).list())


def test_cancel_and_refusals(service, tmp_path):
    client = modbots.Client(service.address, token=TOKEN)
    path = tmp_path / "long.toml"
    path.write_text(SMALL_RUN.format(controller="copy", seed=1).replace(
        "generations = 3", "generations = 400"))
    id, _ = client.submit(path)
    status = client.cancel(id)
    assert status["id"] == id
    assert [e for e in client.watch(id)][-1]["state"] == "cancelled"

    with pytest.raises(modbots.ServiceError) as refused:
        client.results("no-such-experiment")
    assert refused.value.code == "NotFound"
    with pytest.raises(modbots.ServiceError) as refused:
        client.submit("controller = 'sine'\npopulaton = 4\n")
    assert refused.value.code == "InvalidArgument" and "populaton" in str(refused.value)
    with pytest.raises(modbots.ServiceError) as refused:
        modbots.Client(service.address, token="a-wrong-token-0123456789").list()
    assert refused.value.code == "Unauthenticated"
    with pytest.raises(ValueError, match="token"):
        modbots.Client(service.address, token="short")
    with pytest.raises(TypeError, match="config"):
        client.submit(42)


def test_no_service_is_a_connection_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConnectionError, match=f"127.0.0.1:{port}"):
        modbots.Client(f"127.0.0.1:{port}", token=TOKEN)


def test_watch_resumes_across_a_restart_of_the_service(tmp_path):
    data = tmp_path / "data"
    service = Service(data)
    try:
        client = modbots.Client(service.address, token=TOKEN)
        config = SMALL_RUN.format(controller="decentralized", seed=3).replace(
            "generations = 3", "generations = 12")
        id, _ = client.submit(config)
        seen = []
        final = None
        for event in client.watch(id):
            if event["event"] == "generation":
                seen.append(event["generation"])
                if event["generation"] == 2:
                    # The service dies and comes back on the same port and data.
                    address = service.address
                    service.kill()
                    service = Service(data, listen=address)
            else:
                final = event["state"]
        assert seen == list(range(13)), seen
        assert final == "finished"
    finally:
        service.stop()
