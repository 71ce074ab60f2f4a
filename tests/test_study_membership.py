"""Study membership: every route of the app that takes a study or a participant refuses accounts
that are not members of that study (and members whose role is too small), lists show only the
user's studies, members are managed through the API, the CLI and the dashboard (audited), and the
migration backfills the studies that exist."""

from __future__ import annotations

import json
import re

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, text

from server.services import accounts, enrolment, membership, studies
from server.services.errors import ConflictError
from server.storage import make_engine, make_session_factory, upgrade
from server.storage.tables import AuditEntry, StudyMember, User
from server.web.dashboard.live import _may_watch
from tests.e2e.support import build_app, make_settings
from tests.test_web_participant import ORIGIN, PROTOCOL

PASSWORD = "correct horse battery staple"

#: The smallest role in the study each route needs. Every route of the app that takes a study or a
#: participant must be listed here (a new one fails :func:`test_every_study_route_is_listed`).
ROUTE_ROLES: dict[tuple[str, str], str] = {
    ("GET", "/api/studies/{study_ref}"): "analyst",
    ("PATCH", "/api/studies/{study_ref}"): "experimenter",
    ("GET", "/api/studies/{study_ref}/protocol"): "analyst",
    ("PUT", "/api/studies/{study_ref}/protocol"): "experimenter",
    ("GET", "/api/studies/{study_ref}/blinding"): "analyst",
    ("POST", "/api/studies/{study_ref}/participants"): "experimenter",
    ("GET", "/api/studies/{study_ref}/participants"): "analyst",
    ("POST", "/api/studies/{study_ref}/participants/{code}/withdraw"): "experimenter",
    ("POST", "/api/studies/{study_ref}/participants/{code}/link"): "experimenter",
    ("GET", "/api/studies/{study_ref}/audit"): "experimenter",
    ("POST", "/api/studies/{study_ref}/export"): "analyst",
    ("GET", "/api/studies/{study_ref}/members"): "analyst",
    ("PUT", "/api/studies/{study_ref}/members/{username}"): "owner",
    ("DELETE", "/api/studies/{study_ref}/members/{username}"): "owner",
    ("GET", "/dashboard/studies/{study_id}"): "analyst",
    ("POST", "/dashboard/studies/{study_id}/enrol"): "experimenter",
    ("POST", "/dashboard/studies/{study_id}/test-run"): "experimenter",
    ("GET", "/dashboard/studies/{study_id}/links/{batch_id}"): "analyst",
    ("POST", "/dashboard/studies/{study_id}/participants/{code}/{action}"): "experimenter",
    ("POST", "/dashboard/studies/{study_id}/export"): "analyst",
    ("POST", "/dashboard/studies/{study_id}/members"): "owner",
    ("GET", "/dashboard/live/{participant_id}"): "analyst",
    ("GET", "/dashboard/live/{participant_id}/status"): "analyst",
    ("POST", "/dashboard/live/{participant_id}/{action}"): "experimenter",
    ("GET", "/dashboard/live/{participant_id}/viewer/"): "analyst",
    ("WEBSOCKET", "/dashboard/live/{participant_id}/viewer"): "analyst",
    ("GET", "/dashboard/builder/studies/{study_id}"): "experimenter",
    ("POST", "/dashboard/builder/studies/{study_id}"): "experimenter",
}
STUDY_PARAMETERS = ("{study_ref}", "{study_id}", "{participant_id}")
RANK = {"analyst": 0, "experimenter": 1, "owner": 2}
#: account -> (global role, role in the study or None)
ACCOUNTS = {
    "olive": ("experimenter", "owner"),
    "erin": ("experimenter", "experimenter"),
    "ana": ("analyst", "analyst"),
    "eve": ("experimenter", "analyst"),
    "xavier": ("experimenter", None),
    "nadia": ("analyst", None),
}


def app_routes(app) -> list[tuple[str, str]]:
    """(method, path) of every route of the app, included routers walked (with their include
    prefixes), websockets as WEBSOCKET."""
    found = []
    stack = [("", route) for route in app.routes]
    while stack:
        prefix, route = stack.pop()
        if hasattr(route, "original_router"):  # an included router
            inner = prefix + route.include_context.prefix
            stack.extend((inner, r) for r in route.original_router.routes)
            continue
        methods = getattr(route, "methods", None)
        for method in sorted(methods - {"HEAD"}) if methods else ["WEBSOCKET"]:
            found.append((method, prefix + route.path))
    return found


def study_routes(app) -> list[tuple[str, str]]:
    return sorted({r for r in app_routes(app) if any(p in r[1] for p in STUDY_PARAMETERS)})


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("members"))
    app = build_app(settings)
    from server.protocols import load_protocol

    with TestClient(app) as client:
        with app.state.session_factory() as db:
            users = {name: accounts.create_user(db, username=name, role=role, password=PASSWORD, actor="test")
                     for name, (role, _) in ACCOUNTS.items()}
            protocol, source = load_protocol(PROTOCOL)
            study = studies.create_study(db, protocol, source, actor="user:olive", owner=users["olive"])
            for name, (_, role) in ACCOUNTS.items():
                if role not in (None, "owner"):
                    membership.set_member(db, study, username=name, role=role, actor="test")
            (person,) = enrolment.enroll(db, study, 1, actor="test", base_url="http://testserver")
            participant = enrolment.participant_by_token(db, person.token)
            ids = {"study_id": study.id, "study_name": study.name, "participant_id": participant.id,
                   "code": participant.code}
            tokens = {name: accounts.issue_token(db, users[name], ttl_s=3600)[0] for name in ACCOUNTS}
        yield client, app, ids, tokens


def _url(path: str, ids: dict) -> str:
    return (path.replace("{study_ref}", ids["study_name"]).replace("{study_id}", str(ids["study_id"]))
            .replace("{participant_id}", str(ids["participant_id"])).replace("{code}", ids["code"])
            .replace("{batch_id}", "no-such-batch").replace("{username}", "ana")
            .replace("/{action}", "/reissue" if "/participants/" in path else "/abort"))


def _call(client: TestClient, token: str, method: str, path: str, ids: dict):
    client.cookies.clear()
    client.cookies.set("teleop_session", token)
    kwargs = {"headers": ORIGIN, "follow_redirects": False}
    if method in ("PUT",) and path.startswith("/api/"):
        kwargs["json"] = {"role": "analyst"} if "/members/" in path else {}
    elif method in ("POST", "PATCH") and path.startswith("/api/"):
        kwargs["json"] = {}
    elif method == "POST":
        kwargs["data"] = {"action": "check", "protocol": ""}
    if method == "DELETE":
        return client.delete(_url(path, ids).replace("/ana", "/nobody"), **kwargs)
    return client.request(method, _url(path, ids), **kwargs)


NO_SUCH = {"study_id": 99999, "study_name": "no_such_study", "participant_id": 99999, "code": "P9999"}


def _masked(body: str, ids: dict) -> str:
    """The answer with the study or participant it names replaced by placeholders."""
    for old, new in ((f"'{ids['study_name']}'", "<study>"), (f"study {ids['study_id']}.", "study <id>."),
                     (f"participant {ids['participant_id']}.", "participant <id>.")):
        body = body.replace(old, new)
    return body


def _refused(response) -> bool:
    """The gate's answers: 401/403, or the 404 of a study or participant that does not exist."""
    if response.status_code in (401, 403):
        return True
    body = response.text
    return response.status_code == 404 and bool(
        re.search(r"no study|There is no study|There is no participant", body))


def test_every_study_route_is_listed(lab):
    _client, app, _ids, _tokens = lab
    assert study_routes(app) == sorted(ROUTE_ROLES), "a route that takes a study needs its role in ROUTE_ROLES"


@pytest.mark.parametrize("route", sorted(k for k in ROUTE_ROLES if k[0] != "WEBSOCKET"), ids="{0[0]} {0[1]}".format)
def test_each_route_admits_members_with_the_role_and_refuses_others(lab, route):
    client, _app, ids, tokens = lab
    method, path = route
    needed = RANK[ROUTE_ROLES[route]]
    for name, (_, role) in ACCOUNTS.items():
        response = _call(client, tokens[name], method, path, ids)
        if role is None:
            assert _refused(response), (name, response.status_code, response.text)
            # A non-member learns nothing: the answer is that of a study that does not exist (404), or
            # the refusal of their account's role that every study gets.
            absent = _call(client, tokens[name], method, path, NO_SUCH)
            assert (response.status_code, _masked(response.text, ids)) == (absent.status_code, _masked(absent.text, NO_SUCH))
            assert response.status_code == 404 or "may not" in response.text
        elif RANK[role] < needed:
            assert response.status_code == 403, (name, response.status_code, response.text)
        else:
            assert not _refused(response), (name, response.status_code, response.text)


def test_the_live_viewer_socket_admits_members_only(lab):
    """Without a live session every socket closes, so the gate the socket runs first (``_may_watch``)
    is asked directly, on the connection scope such a socket has."""
    client, app, ids, tokens = lab
    from starlette.requests import HTTPConnection
    from starlette.websockets import WebSocketDisconnect

    for name, (_, role) in ACCOUNTS.items():
        cookie = f"teleop_session={tokens[name]}".encode()
        scope = {"type": "websocket", "app": app, "path": f"/dashboard/live/{ids['participant_id']}/viewer",
                 "headers": [(b"cookie", cookie), (b"origin", b"http://testserver")]}
        assert _may_watch(HTTPConnection(scope), ids["participant_id"]) is (role is not None), name
        client.cookies.clear()
        client.cookies.set("teleop_session", tokens[name])
        with pytest.raises(WebSocketDisconnect) as closed:
            with client.websocket_connect(f"/dashboard/live/{ids['participant_id']}/viewer", headers=ORIGIN):
                pass
        assert closed.value.code == 1008


def test_lists_show_only_the_users_studies(lab):
    client, app, ids, tokens = lab
    from server.protocols import load_protocol

    with app.state.session_factory() as db:
        protocol, source = load_protocol(PROTOCOL)
        other = studies.create_study(db, protocol, source, actor="user:xavier", name="other_lab",
                                     owner=accounts.get_user(db, "xavier"))
        other_id = other.id
    for name, expected in (("ana", {ids["study_name"]}), ("xavier", {"other_lab"}), ("nadia", set())):
        client.cookies.clear()
        listed = client.get("/api/studies", headers={"Authorization": f"Bearer {tokens[name]}"}).json()
        assert {s["name"] for s in listed} == expected
        client.cookies.set("teleop_session", tokens[name])
        overview = client.get("/dashboard").text
        assert (f"/dashboard/studies/{other_id}" in overview) is ("other_lab" in expected)
        assert (f"/dashboard/studies/{ids['study_id']}\"" in overview) is (ids["study_name"] in expected)


def test_a_new_study_is_owned_by_its_creator_and_members_are_managed_and_audited(lab):
    client, app, ids, tokens = lab
    client.cookies.clear()
    erin = {"Authorization": f"Bearer {tokens['erin']}"}
    yaml = PROTOCOL.read_text()
    created = client.post("/api/studies", json={"protocol_yaml": yaml, "name": "erins_study"}, headers=erin)
    assert created.status_code == 201, created.text
    members = client.get("/api/studies/erins_study/members", headers=erin).json()
    assert [(m["username"], m["role"]) for m in members] == [("erin", "owner")]
    # The last owner can neither leave nor be demoted.
    refused = client.delete("/api/studies/erins_study/members/erin", headers=erin)
    assert refused.status_code == 409 and "last owner" in refused.json()["detail"]
    assert client.put("/api/studies/erins_study/members/erin", json={"role": "analyst"}, headers=erin).status_code == 409
    # An analyst account is only ever an analyst in a study.
    refused = client.put("/api/studies/erins_study/members/nadia", json={"role": "owner"}, headers=erin)
    assert refused.status_code == 409 and "analyst account" in refused.json()["detail"]
    assert client.put("/api/studies/erins_study/members/nadia", json={"role": "analyst"}, headers=erin).status_code == 200
    assert client.put("/api/studies/erins_study/members/nobody", json={"role": "analyst"}, headers=erin).status_code == 404
    assert client.put("/api/studies/erins_study/members/nadia", json={"role": "boss"}, headers=erin).status_code == 422
    assert client.put("/api/studies/erins_study/members/xavier", json={"role": "owner"}, headers=erin).status_code == 200
    assert client.delete("/api/studies/erins_study/members/erin", headers=erin).status_code == 204
    # erin is no longer a member: the study does not exist for her.
    assert client.get("/api/studies/erins_study", headers=erin).status_code == 404
    with app.state.session_factory() as db:
        study = studies.get_study(db, "erins_study")
        actions = [(e.action, e.detail.get("username", e.detail.get("owner")), e.detail.get("role"))
                   for e in db.scalars(select(AuditEntry).where(AuditEntry.study_id == study.id))]
    assert actions == [
        ("study.create", "erin", None), ("study.member_add", "nadia", "analyst"),
        ("study.member_add", "xavier", "owner"), ("study.member_remove", "erin", "owner"),
    ]


def test_the_dashboard_members_section(lab):
    client, app, ids, tokens = lab
    study_page = f"/dashboard/studies/{ids['study_id']}"
    client.cookies.clear()
    client.cookies.set("teleop_session", tokens["olive"])
    page = client.get(study_page).text
    assert 'id="member-form"' in page and 'data-member="ana"' in page and 'data-member="xavier"' not in page
    response = client.post(f"{study_page}/members", data={"username": "xavier", "role": "analyst"}, headers=ORIGIN,
                           follow_redirects=False)
    assert response.status_code == 303
    assert 'data-member="xavier"' in client.get(study_page).text
    refused = client.post(f"{study_page}/members", data={"username": "olive", "remove": "yes"}, headers=ORIGIN)
    assert refused.status_code == 409 and "last owner" in refused.text
    response = client.post(f"{study_page}/members", data={"username": "xavier", "remove": "yes"}, headers=ORIGIN,
                           follow_redirects=False)
    assert response.status_code == 303 and 'data-member="xavier"' not in client.get(study_page).text
    # An experimenter member sees the members but no form to change them.
    client.cookies.set("teleop_session", tokens["erin"])
    page = client.get(study_page).text
    assert 'data-member="olive"' in page and 'id="member-form"' not in page and 'id="enrol-submit"' in page
    client.cookies.set("teleop_session", tokens["eve"])  # an experimenter account, analyst in this study
    assert 'id="enrol-submit"' not in client.get(study_page).text
    with app.state.session_factory() as db:
        added = db.scalar(select(AuditEntry).where(AuditEntry.action == "study.member_add",
                                                   AuditEntry.actor == "user:olive"))
    assert added.detail == {"username": "xavier", "role": "analyst"}


def test_admins_reach_every_study_without_being_members(lab):
    client, app, ids, _tokens = lab
    with app.state.session_factory() as db:
        root = accounts.create_user(db, username="root", role="admin", password=PASSWORD, actor="test")
        token = accounts.issue_token(db, root, ttl_s=3600)[0]
    client.cookies.clear()
    headers = {"Authorization": f"Bearer {token}"}
    assert client.get(f"/api/studies/{ids['study_name']}/audit", headers=headers).status_code == 200
    assert client.put(f"/api/studies/{ids['study_name']}/members/nadia", json={"role": "analyst"},
                      headers=headers).status_code == 200


def test_cli_owner_and_member_commands(sqlite_url, capsys):
    from server.cli import main

    upgrade(sqlite_url)
    engine = make_engine(sqlite_url)
    with make_session_factory(engine)() as db:
        for name, role in (("olive", "experimenter"), ("nadia", "analyst")):
            accounts.create_user(db, username=name, role=role, password=PASSWORD, actor="test")
    assert main(["study", "create", str(PROTOCOL), "--db", sqlite_url, "--owner", "olive", "--no-check-files"]) == 0
    name = re.search(r"created study \d+ '(\w+)'", capsys.readouterr().out).group(1)
    assert main(["study", "member", "add", name, "nadia", "--role", "analyst", "--db", sqlite_url]) == 0
    capsys.readouterr()
    assert main(["study", "member", "list", name, "--json", "--db", sqlite_url]) == 0
    assert json.loads(capsys.readouterr().out) == [{"username": "olive", "role": "owner"},
                                                   {"username": "nadia", "role": "analyst"}]
    assert main(["study", "member", "remove", name, "olive", "--db", sqlite_url]) == 2
    assert "last owner" in capsys.readouterr().err
    assert main(["study", "member", "remove", name, "nadia", "--db", sqlite_url]) == 0
    with make_session_factory(engine)() as db:
        actions = [e.action for e in db.scalars(select(AuditEntry).where(AuditEntry.action.like("study.member%")))]
        assert actions == ["study.member_add", "study.member_remove"]
        with pytest.raises(ConflictError, match="analyst account"):
            studies.create_study(db, studies.version_protocol(studies.latest_version(db, studies.get_study(db, name))),
                                 "x", actor="t", name="analysts_own", owner=accounts.get_user(db, "nadia"))
    engine.dispose()


def test_the_migration_backfills_existing_studies(db_url):
    """At 0005 (roles global): a study created through the API by olive, which erin (experimenter) enrolled
    into and ana (analyst) exported; and a study created with the CLI (its lab unknown)."""
    engine = make_engine(db_url)
    assert upgrade(engine=engine, revision="0005") == "0005"
    with engine.begin() as connection:
        for name, role in (("root", "admin"), ("olive", "experimenter"), ("erin", "experimenter"),
                           ("ana", "analyst"), ("nadia", "analyst")):
            connection.execute(text("INSERT INTO users (username, password_hash, role, is_active, created_at) "
                                    "VALUES (:name, 'x', :role, TRUE, '2026-12-01')"), {"name": name, "role": role})
        for name, creator in (("api_study", "user:olive"), ("cli_study", "cli:lab")):
            connection.execute(text("INSERT INTO studies (name, title, seed, enrolment, participant_count, created_at,"
                                    " created_by) VALUES (:name, 't', 1, 'open', 0, '2026-12-01', :creator)"),
                               {"name": name, "creator": creator})
        for actor, action in (("user:olive", "study.create"), ("user:erin", "enrol"), ("user:ana", "study.export"),
                              ("user:root", "study.export")):
            connection.execute(text("INSERT INTO audit_log (at, actor, action, study_id, detail) "
                                    "VALUES ('2026-12-02', :actor, :action, 1, '{}')"), {"actor": actor, "action": action})
    assert upgrade(engine=engine) == "0006"
    with make_session_factory(engine)() as db:
        rows = db.execute(select(StudyMember.study_id, User.username, StudyMember.role)
                          .join(User, User.id == StudyMember.user_id).order_by(StudyMember.study_id, User.username))
        assert [tuple(r) for r in rows] == [
            (1, "ana", "analyst"), (1, "erin", "experimenter"), (1, "olive", "owner"),
            (2, "ana", "analyst"), (2, "erin", "owner"), (2, "nadia", "analyst"), (2, "olive", "owner"),
        ]
    engine.dispose()
