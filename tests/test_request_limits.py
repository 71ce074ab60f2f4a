"""Request bodies are capped before any route reads them: 413, and the server's memory unchanged."""

from __future__ import annotations

import socket

import pytest

from tests.e2e.support import ServerThread, build_app, free_port, make_settings

BIG = 200 * 1024 * 1024


def rss_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("limits"), port=free_port())
    with ServerThread(build_app(settings), settings.port) as server:
        yield server, settings


def status_of(response: bytes) -> int:
    return int(response.split(b" ", 2)[1])


def read_response(sock: socket.socket) -> bytes:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    return data


def test_a_declared_200_mib_body_is_refused_unread(served):
    server, _ = served
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        sock.sendall(
            b"POST /p/" + b"x" * 32 + b"/consent HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/x-www-form-urlencoded\r\n"
            + f"Content-Length: {BIG}\r\n\r\n".encode()
        )
        response = read_response(sock)
    assert status_of(response) == 413
    assert b"request body larger than 2097152 bytes" in response


@pytest.mark.parametrize("path", ["/p/" + "x" * 32 + "/consent", "/api/studies"])
def test_a_streamed_200_mib_body_is_cut_off_and_the_memory_stays(served, path):
    """Chunked, with no length: the server reads up to the cap, answers 413 and closes."""
    server, _ = served
    before = rss_bytes()
    chunk = b"a" * 65536
    framed = f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n"
    sent = 0
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock:
        sock.sendall(
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            "Transfer-Encoding: chunked\r\n\r\n".encode()
        )
        try:
            while sent < BIG:
                sock.sendall(framed)
                sent += len(chunk)
            sock.sendall(b"0\r\n\r\n")
        except (BrokenPipeError, ConnectionResetError):
            pass
        response = read_response(sock)
    assert status_of(response) == 413
    assert sent < BIG, "the server stopped reading at the cap"
    assert rss_bytes() - before < 50 * 1024 * 1024


def test_small_bodies_pass_and_the_cap_is_a_setting(served, tmp_path):
    from fastapi.testclient import TestClient

    server, settings = served
    big_settings = make_settings(tmp_path, max_request_bytes=4096)
    client = TestClient(build_app(big_settings))
    assert client.post("/api/auth/login", json={"username": "nobody", "password": "x" * 20}).status_code == 401
    refused = client.post("/api/auth/login", json={"username": "nobody", "password": "x" * 5000})
    assert refused.status_code == 413 and refused.json() == {"detail": "request body larger than 4096 bytes"}
