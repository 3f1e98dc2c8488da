"""A real gRPC encoder server on a free port, called through EncoderClient (and a raw stub for
what the client would refuse to send)."""

import time
from collections.abc import Iterator

import grpc
import numpy as np
import pytest
from prometheus_client import REGISTRY

from ovsg.common import grpc_util
from ovsg.common.encoder_client import EncoderClient
from ovsg.common.errors import InvalidInput
from ovsg.common.limits import MAX_TEXT_CHARS
from ovsg.encoder.server import SERVICE_NAME, create_server
from ovsg.encoder.service import EncoderService
from ovsg.v1 import encoder_pb2, encoder_pb2_grpc

S = 64


def queue_depth() -> float:
    return REGISTRY.get_sample_value("ovsg_encoder_queue_depth", {"kind": "image"}) or 0.0


@pytest.fixture(scope="module")
def probe_server() -> Iterator[tuple[EncoderService, str]]:
    service = EncoderService("probe-color", max_wait_ms=2)
    server = create_server(service, "127.0.0.1:0").start()
    yield service, f"127.0.0.1:{server.port}"
    server.stop(0)
    service.close()


@pytest.fixture()
def client(probe_server: tuple[EncoderService, str]) -> Iterator[EncoderClient]:
    with EncoderClient(probe_server[1], timeout_s=10) as c:
        yield c


def test_info_and_health(client: EncoderClient, probe_server: tuple[EncoderService, str]) -> None:
    info = client.info()
    assert (info.name, info.dim, info.input_size, info.logit_scale) == ("probe-color", 8, S, 100.0)
    assert grpc_util.check_health(probe_server[1], SERVICE_NAME)


def test_images_match_in_process_and_keep_order_across_chunks(
    client: EncoderClient, probe_server: tuple[EncoderService, str]
) -> None:
    crops = np.random.default_rng(1).integers(0, 256, (150, S, S, 3), dtype=np.uint8)  # 5 requests of <= 32
    crops[::7] = (255, 0, 0)  # some rows with a known answer
    remote = client.encode_images(crops)
    assert remote.shape == (150, 8) and remote.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(remote, axis=1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(remote, probe_server[0].encode_images(crops))
    assert (remote[::7].argmax(axis=1) == 0).all()
    assert client.encode_images(np.zeros((0, S, S, 3), np.uint8)).shape == (0, 8)


def test_texts_keep_zero_rows(client: EncoderClient) -> None:
    out = client.encode_texts(["red"] * 300 + ["a chair"])  # two requests
    assert out.shape == (301, 8)
    assert (out[:300, 0] == 1).all() and not out[300].any()


def test_wrong_size_is_invalid_argument(client: EncoderClient) -> None:
    with pytest.raises(InvalidInput, match="64x64"):
        client.encode_images(np.zeros((2, 32, 32, 3), np.uint8))


def test_pixel_count_mismatch_is_invalid_argument(probe_server: tuple[EncoderService, str]) -> None:
    with grpc.insecure_channel(probe_server[1]) as channel:
        stub = encoder_pb2_grpc.EncoderStub(channel)
        request = encoder_pb2.EncodeImagesRequest(count=2, height=S, width=S, pixels=b"\0" * (S * S * 3))
        with pytest.raises(grpc.RpcError) as err:
            stub.EncodeImages(request, timeout=10)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "count*height*width*3" in err.value.details()


def test_full_queue_is_resource_exhausted() -> None:
    # One row may wait (max_queue=1) and a batch waits up to 2 s to fill: the second caller is refused.
    service = EncoderService("probe-color", max_batch=64, max_wait_ms=2000, max_queue=1)
    server = create_server(service, "127.0.0.1:0").start()
    port = server.port
    one = encoder_pb2.EncodeImagesRequest(count=1, height=S, width=S, pixels=b"\0" * (S * S * 3))
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:  # a plain channel: no retries
            stub = encoder_pb2_grpc.EncoderStub(channel)
            waiting = stub.EncodeImages.future(one, timeout=20)
            deadline = time.monotonic() + 10
            while queue_depth() < 1 and time.monotonic() < deadline:  # until the first call is queued
                time.sleep(0.005)
            with pytest.raises(grpc.RpcError) as err:
                stub.EncodeImages(one, timeout=20)
            assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            assert grpc_util.from_matrix(waiting.result()).shape == (1, 8)
    finally:
        server.stop(0)
        service.close()


def test_text_over_the_limit_is_invalid_input(client: EncoderClient) -> None:
    with pytest.raises(InvalidInput, match=f"longer than {MAX_TEXT_CHARS} characters"):
        client.encode_texts(["red " * MAX_TEXT_CHARS])
