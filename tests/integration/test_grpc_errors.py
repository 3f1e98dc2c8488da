"""Every OvsgError raised in a servicer comes back from a real gRPC call as the same class with the
same message (the ovsg-error trailing metadata), and only transient ones are retried by the
channel."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest

from ovsg.common import errors, grpc_util
from ovsg.v1 import query_pb2, query_pb2_grpc

ERROR_CLASSES = errors._subclasses(errors.OvsgError)


class RaisingQuery(query_pb2_grpc.QueryServicer):
    """Raises the OvsgError named by the request's text, counting the calls it got."""

    def __init__(self) -> None:
        self.calls = 0

    @grpc_util.map_errors
    def Search(self, request: query_pb2.SearchRequest, context: grpc.ServicerContext) -> None:
        self.calls += 1
        raise errors.error_class(request.text)(f"raised {request.text}")


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[RaisingQuery, query_pb2_grpc.QueryStub]]:
    servicer = RaisingQuery()
    binding = grpc_util.ServiceBinding(query_pb2_grpc.add_QueryServicer_to_server, servicer, "ovsg.v1.Query")
    server = grpc_util.build_server("127.0.0.1:0", [binding], "raising").start()
    with grpc_util.make_channel(f"127.0.0.1:{server.port}") as channel:
        yield servicer, query_pb2_grpc.QueryStub(channel)
    server.stop(0)


@pytest.mark.parametrize("cls", ERROR_CLASSES, ids=lambda c: c.__name__)
def test_each_error_round_trips_to_its_class(served, cls: type[errors.OvsgError]) -> None:
    servicer, stub = served
    before = servicer.calls
    with pytest.raises(grpc.RpcError) as err:
        stub.Search(query_pb2.SearchRequest(scene_id="x", text=cls.code), timeout=20)
    back = errors.from_grpc_error(err.value)
    assert type(back) is cls and back.message == f"raised {cls.code}"
    assert err.value.code() == cls.grpc_status
    # The channel's retry policy (5 attempts) applies to transient errors only.
    assert servicer.calls - before == (5 if cls.transient else 1)


def test_classes_sharing_a_status_stay_apart() -> None:
    shared = [c for c in ERROR_CLASSES if c.grpc_status == grpc.StatusCode.FAILED_PRECONDITION]
    assert {errors.Conflict, errors.ModelUnavailable} <= set(shared)
    assert not errors.TooLarge.transient and errors.TooLarge.grpc_status != errors.Overloaded.grpc_status
