"""The page's case list over a real websocket: answered from the hub's case store, at most
CASE_LISTS_PER_S a second per client, and only the newest one waits to be sent."""

from __future__ import annotations

from typing import Any, cast

from remote_fakes import FakeClock
from test_server import TOKEN, recv_json, send, start
from websockets.asyncio.client import connect

from roverd.adapters.web_remote import WebRemote, _Client
from roverd.app.config import RemoteConfig
from roverd.core.remote import CaseEntry, CasesMessage, PongMessage
from roverd.core.remote_session import CASE_LISTS_PER_S


def listing(after: int) -> CasesMessage:
    return CasesMessage(version=7, after=after, cases=[
        CaseEntry(serial=s, command="F", source="demonstration", excluded=s == 2,
                  thumb="/9j/" if s > after else "") for s in (1, 2, 3)
    ])


async def test_a_page_gets_the_list_and_a_flood_of_requests_is_refused() -> None:
    asked: list[int] = []

    def case_list(after: int) -> CasesMessage:
        asked.append(after)
        return listing(after)

    clock = FakeClock()  # time stands still: exactly the burst is answered
    async with start(RemoteConfig(host="127.0.0.1", port=0, hold_timeout_s=1.0), clock) as served, \
            connect(served.ws_url(), origin=served.origin) as ws:
        served.hub.hub.case_list = case_list
        await send(ws, type="cases", after=2)
        answer = await recv_json(ws, "cases")
        assert answer["version"] == 7 and answer["after"] == 2
        entries = cast(list[dict[str, object]], answer["cases"])
        assert [(c["serial"], c["excluded"], c["thumb"]) for c in entries] == [
            (1, False, ""), (2, True, ""), (3, False, "/9j/")]
        for _ in range(5):
            await send(ws, type="cases", after=0)
        refusal = await recv_json(ws, "error")
        assert refusal["field"] == "(rate)" and "lists a second" in str(refusal["message"])
        await send(ws, type="ping", id=9)
        await recv_json(ws, "pong")  # every request before it was handled
        assert len(asked) == CASE_LISTS_PER_S  # the first, then one more token, then refused
        clock.t += 1.0
        await send(ws, type="cases", after=3)
        while (await recv_json(ws, "cases"))["after"] != 3:  # (the flood's one answer may come first)
            pass  # a second later: answered again (recv_json times out otherwise)


def test_only_the_newest_case_list_waits_to_be_sent() -> None:
    remote = WebRemote(RemoteConfig(host="127.0.0.1", port=0), TOKEN)
    client = _Client(id="web-1", ws=cast(Any, None))
    remote._deliver(client, listing(0))
    remote._deliver(client, PongMessage(id=3))
    remote._deliver(client, listing(3))
    assert client.cases is not None and '"after":3' in client.cases
    assert client.notices == ['{"v":1,"type":"pong","id":3}']  # the list does not queue beside them
