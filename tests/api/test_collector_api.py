"""Status, events and commands over real HTTP, with the driver thread as the collector."""

from __future__ import annotations

import time

import httpx
import pytest
from fastapi import APIRouter

from api.server import RunningServer
from collector.board import StatusBoard
from schemas.collector import PromptConfirmation
from tests.api.conftest import AUTH, TOKEN, Driver, ServerFactory

COMMANDS = ["pause", "resume", "stop"]
BAD_AUTH = {
    "no token": {},
    "wrong token": {"Authorization": "Bearer not-the-token"},
    "token as basic auth": {"Authorization": f"Basic {TOKEN}"},
    "token without scheme": {"Authorization": TOKEN},
}


def wait_until(predicate: object, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if callable(predicate) and predicate():
            return
        time.sleep(0.02)
    raise AssertionError("condition not reached in time")


def test_health_and_status(client: httpx.Client, driver: Driver) -> None:
    assert client.get("/api/v1/health").json()["collector"] is True
    driver.start_round()
    driver.publish_sample()
    body = client.get("/api/v1/collector/status").json()
    assert body["state"] == "collecting"
    assert body["acknowledged"] == 1
    assert body["round"]["points_done"] == 1


def test_events_after(client: httpx.Client, board: StatusBoard) -> None:
    for i in range(5):
        board.event("info", f"message {i}")
    all_events = client.get("/api/v1/collector/events").json()
    assert [e["message"] for e in all_events] == [f"message {i}" for i in range(5)]
    later = client.get("/api/v1/collector/events", params={"after": all_events[2]["seq"]}).json()
    assert [e["message"] for e in later] == ["message 3", "message 4"]
    bad = client.get("/api/v1/collector/events", params={"after": "soon"})
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["field"] == "query.after"


@pytest.mark.parametrize("how", list(BAD_AUTH))
@pytest.mark.parametrize("command", [*COMMANDS, "confirm"])
def test_state_changes_need_the_token(
    client: httpx.Client, driver: Driver, command: str, how: str
) -> None:
    prompt = driver.raise_reset()
    path = (
        f"/api/v1/collector/prompts/{prompt.id}/confirm"
        if command == "confirm"
        else f"/api/v1/collector/{command}"
    )
    response = client.post(path, headers=BAD_AUTH[how], json={"description": "wool and felt"})
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert "DATA_DIR/operator_token" in response.json()["detail"]
    time.sleep(0.1)  # the driver polls every 20 ms: give a wrongly queued command time to land
    assert driver.commands == []


@pytest.mark.parametrize("command", COMMANDS)
def test_command_with_token_reaches_the_board(
    client: httpx.Client, driver: Driver, command: str
) -> None:
    response = client.post(f"/api/v1/collector/{command}", headers=AUTH)
    assert response.status_code == 202
    assert response.json() == {"accepted": True, "command": command}
    assert driver.wait_for(command).name == command


def test_confirm_reset_with_token(client: httpx.Client, driver: Driver) -> None:
    prompt = driver.raise_reset()
    response = client.post(
        f"/api/v1/collector/prompts/{prompt.id}/confirm",
        headers=AUTH,
        json={"description": "denim, a hidden nut under foam", "objects": 7},
    )
    assert response.status_code == 202
    assert response.json() == {"accepted": True, "command": "confirm"}
    command = driver.wait_for("confirm")
    assert command.prompt_id == prompt.id
    assert command.confirmation == PromptConfirmation(
        description="denim, a hidden nut under foam", objects=7
    )
    wait_until(lambda: client.get("/api/v1/collector/status").json()["state"] == "collecting")
    status = client.get("/api/v1/collector/status").json()
    assert status["prompt"] is None
    assert status["round"]["description"] == "denim, a hidden nut under foam"


def test_confirm_fault_without_body(client: httpx.Client, driver: Driver) -> None:
    prompt = driver.raise_fault()
    response = client.post(f"/api/v1/collector/prompts/{prompt.id}/confirm", headers=AUTH)
    assert response.status_code == 202
    assert driver.wait_for("confirm").confirmation == PromptConfirmation()


@pytest.mark.parametrize(
    ("body", "field", "says"),
    [
        ({"description": "ab"}, "body.description", "at least 3 characters"),
        ({"description": "wool", "objects": "many"}, "body.objects", "valid integer"),
        ({"description": "wool", "objects": 0}, "body.objects", "greater than or equal to 1"),
        ({"description": "wool", "colour": "red"}, "body.colour", "unknown field"),
        ({"description": 42}, "body.description", "valid string"),
        ({}, "body.description", "describe the new surface"),  # the reset needs one
    ],
)
def test_malformed_confirm_is_422_with_readable_messages(
    client: httpx.Client, driver: Driver, body: dict[str, object], field: str, says: str
) -> None:
    prompt = driver.raise_reset()
    response = client.post(
        f"/api/v1/collector/prompts/{prompt.id}/confirm", headers=AUTH, json=body
    )
    assert response.status_code == 422
    problems = response.json()["detail"]
    assert [p["field"] for p in problems] == [field]
    assert says in problems[0]["message"]
    assert response.json()["summary"].startswith(f"{field}: ")
    time.sleep(0.1)
    assert driver.commands == []


def test_invalid_json_is_422(client: httpx.Client, driver: Driver) -> None:
    prompt = driver.raise_reset()
    response = client.post(
        f"/api/v1/collector/prompts/{prompt.id}/confirm",
        headers={**AUTH, "Content-Type": "application/json"},
        content=b'{"description": ',
    )
    assert response.status_code == 422
    assert response.json()["detail"][0]["field"] == "body"
    assert "not valid JSON" in response.json()["summary"]


def test_unknown_prompt_is_404(client: httpx.Client, driver: Driver) -> None:
    none_waiting = client.post(
        "/api/v1/collector/prompts/reset-9/confirm", headers=AUTH, json={"description": "wool"}
    )
    assert none_waiting.status_code == 404
    assert "no prompt is waiting" in none_waiting.json()["detail"]

    driver.raise_reset("reset-2")
    stale = client.post(
        "/api/v1/collector/prompts/reset-1/confirm", headers=AUTH, json={"description": "wool"}
    )
    assert stale.status_code == 404
    assert "'reset-2'" in stale.json()["detail"]  # says which prompt is waiting instead
    time.sleep(0.1)
    assert driver.commands == []


def test_openapi_documents_routes_and_bearer_auth(client: httpx.Client) -> None:
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    for path in [
        "/api/v1/health",
        "/api/v1/collector/status",
        "/api/v1/collector/events",
        "/api/v1/collector/events/stream",
        "/api/v1/collector/prompts/{prompt_id}/confirm",
        "/api/v1/collector/pause",
        "/api/v1/collector/thumbnails/camera.png",
        "/api/v1/collector/coverage.png",
    ]:
        assert path in spec["paths"], path
    pause = spec["paths"]["/api/v1/collector/pause"]["post"]
    assert pause["security"] == [{"OperatorToken": []}]
    confirm = spec["paths"]["/api/v1/collector/prompts/{prompt_id}/confirm"]["post"]
    assert confirm["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "/ValidationProblem"
    )


def test_without_board_only_extra_routers(make_server: ServerFactory) -> None:
    extra = APIRouter(prefix="/datasets")

    @extra.get("")
    def datasets() -> list[str]:
        return ["v1"]

    running: RunningServer = make_server(extra_routers=[extra])
    with httpx.Client(base_url=running.url) as http:
        assert http.get("/api/v1/health").json()["collector"] is False
        assert http.get("/api/v1/datasets").json() == ["v1"]
        assert http.get("/api/v1/collector/status").status_code == 404
        assert http.get("/", follow_redirects=False).headers["location"] == "/docs"


def test_operator_page_and_assets_are_served(client: httpx.Client) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert "text/html" in page.headers["content-type"]
    assert 'name="viewport"' in page.text
    for text in [
        page.text,
        client.get("/static/app.js").text,
        client.get("/static/style.css").text,
    ]:
        assert text
        # the rig has no network: nothing may come from a CDN
        assert "http://" not in text and "https://" not in text
