"""Study subcommands: ``protocol validate|schema``, ``study create|list|show|enrolment|member``, ``enroll``,
``export``, ``db upgrade|grant-app-role`` and ``user create|password``.

Every command that touches a database takes ``--db URL`` (default: ``TELEOP_DATABASE_URL``, else the
embedded ``sqlite:///data/teleop-study.db``). ``postgresql://`` URLs are accepted as written.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from server.kernel.cli import add_command
from server.kernel.errors import ConfigError


def _add_db(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--db",
        metavar="URL",
        default=None,
        help="database URL, sqlite:///path or postgresql://user@host/db (default: TELEOP_DATABASE_URL, "
        "else sqlite:///data/teleop-study.db)",
    )


def _add_protocol_file(parser: argparse.ArgumentParser) -> None:
    """The positional protocol FILE and ``--checkpoint-dir``, where its relative checkpoints live."""
    parser.add_argument("file", metavar="FILE", help="protocol YAML file")
    parser.add_argument("--checkpoint-dir", default=None, help="where relative checkpoints live (default: the checkpoints shipped in the package, or TELEOP_CHECKPOINT_DIR)")


def _group(subparsers: argparse._SubParsersAction, name: str, *, help: str, description: str) -> argparse._SubParsersAction:
    """A command group (``teleop-study <name> ACTION``); the chosen action lands in ``<name>_command``."""
    group = subparsers.add_parser(name, help=help, description=description)
    return group.add_subparsers(dest=f"{name}_command", metavar="ACTION", required=True)


def _command(
    subparsers: argparse._SubParsersAction,
    name: str,
    func: Callable[[argparse.Namespace], int],
    *,
    help: str,
    description: str,
    study: bool = False,
    json_help: str | None = None,
) -> argparse.ArgumentParser:
    """A subcommand run by ``func`` taking ``--db``, first the positional STUDY (id or name) when
    ``study``, and ``--json`` (described by ``json_help``) when given."""
    parser = add_command(subparsers, name, func, help=help, description=description, json_help=json_help)
    if study:
        parser.add_argument("study", metavar="STUDY", help="study id or name")
    _add_db(parser)
    return parser


def register(subparsers: argparse._SubParsersAction) -> None:
    # protocol validate
    protocol_sub = _group(subparsers, "protocol", help="work with protocol files",
                          description="Validate study protocol files and print their JSON Schema.")
    p = protocol_sub.add_parser(
        "validate",
        help="check a protocol file",
        description=(
            "Validate a protocol YAML file: the schema (unknown keys, types, positive time limits), "
            "and that every task, robot and action map is registered. Exit 0 when valid, 2 with the "
            "problems otherwise. Checkpoint files are checked only with --check-files."
        ),
    )
    _add_protocol_file(p)
    p.add_argument("--check-files", action="store_true", help="also require every checkpoint file to exist")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_protocol_validate)
    p = protocol_sub.add_parser(
        "schema",
        help="print the JSON Schema of the protocol format",
        description=(
            "Print the JSON Schema of the protocol format, generated from the pydantic models, for "
            "editors with YAML-schema support. The same file ships in the package "
            "(server/protocols/protocol.schema.json); --out rewrites it."
        ),
    )
    p.add_argument("--out", metavar="FILE", default=None, help="write the schema to FILE instead of printing it")
    p.set_defaults(func=cmd_protocol_schema)

    # study create / list / show / enrolment
    study_sub = _group(subparsers, "study", help="create and manage studies", description="Create and manage studies.")
    p = study_sub.add_parser(
        "create",
        help="create a study from a protocol file",
        description=(
            "Validate a protocol file and create a study from it (protocol version 1). Checkpoints must "
            "exist unless --no-check-files. --owner names the account that owns it (manages its members); "
            "without one only admins reach the study until an owner is added with study member add. "
            "Prints the new study's id."
        ),
    )
    _add_protocol_file(p)
    _add_db(p)
    p.add_argument("--seed", type=int, default=None, help="counterbalancing seed (default: the protocol's, else random)")
    p.add_argument("--name", default=None, help="study name (default: the protocol's name)")
    p.add_argument("--owner", metavar="USERNAME", default=None, help="the experimenter or admin account that owns the study")
    p.add_argument("--no-check-files", action="store_true", help="do not require checkpoint files to exist")
    p.add_argument("--json", action="store_true", help='print {"study_id": ...} as JSON')
    p.set_defaults(func=cmd_study_create)

    _command(study_sub, "list", cmd_study_list, help="list studies", description="List the studies in a database.",
             json_help="print JSON")
    _command(study_sub, "show", cmd_study_show, help="show a study, its cohorts and its blinding key",
             description="Show a study's enrolment state, cohort counts and the label-to-map key.", study=True,
             json_help="print JSON")
    p = _command(study_sub, "enrolment", cmd_study_enrolment, help="open, pause or close enrolment",
                 description="Open, pause or close a study's enrolment. Closing is final.", study=True)
    p.add_argument("state", choices=["open", "paused", "closed"], help="new enrolment state")

    p = study_sub.add_parser(
        "member",
        help="list, add or remove a study's members",
        description=(
            "Who may reach a study: owners (manage its members, and run it), experimenters (run it: "
            "enrolment, protocol versions, participants, live sessions, export) and analysts (read it "
            "and export). Admins reach every study. Every change is in the audit log."
        ),
    )
    member_sub = p.add_subparsers(dest="member_command", metavar="ACTION", required=True)
    for action, text in (
        ("add", "Add an account to the study, or change its role there."),
        ("remove", "Remove an account from the study (not its last owner)."),
        ("list", "List the study's members and their roles."),
    ):
        m = member_sub.add_parser(action, help=text.split(",")[0].rstrip(".").lower(), description=text)
        m.add_argument("study", metavar="STUDY", help="study id or name")
        if action != "list":
            m.add_argument("username", metavar="USERNAME", help="the account")
        if action == "add":
            m.add_argument("--role", required=True, choices=["owner", "experimenter", "analyst"],
                           help="its role in the study")
        if action == "list":
            m.add_argument("--json", action="store_true", help="print JSON")
        _add_db(m)
        m.set_defaults(func=cmd_study_member)

    # enroll
    p = _command(
        subparsers,
        "enroll",
        cmd_enroll,
        help="enrol participants and print their links",
        description=(
            "Enrol N participants in a study: each is allocated to a cohort (least completed first) "
            "and to the next counterbalancing sequence of that cohort, and gets a private link. "
            "Links are shown only now."
        ),
        study=True,
    )
    p.add_argument("--n", type=int, required=True, help="number of participants (1-1000)")
    p.add_argument("--site", default=None, help="enrol at this site (only its cohorts are eligible)")
    p.add_argument("--base-url", default=None, help="origin of the links (default TELEOP_PUBLIC_BASE_URL or the server address)")
    p.add_argument("--json", action="store_true", help="print a JSON list of {participant, link, cohort, sequence}")

    # export
    p = _command(
        subparsers,
        "export",
        cmd_export,
        help="write a study's de-identified export",
        description=(
            "Write trials.csv, surveys.csv, ticks.parquet, events.csv, conditions.csv, the protocol "
            "versions, a README describing every column and manifest.json to DIR. Participants appear "
            "under pseudonymous codes only. The export is recorded in the audit log."
        ),
        study=True,
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")

    # db upgrade
    db_sub = _group(subparsers, "db", help="database maintenance", description="Database maintenance.")
    _command(db_sub, "upgrade", cmd_db_upgrade, help="migrate a database to the newest schema",
             description="Create or migrate the database schema to the newest revision (Alembic head).")
    p = _command(
        db_sub,
        "grant-app-role",
        cmd_db_grant_app_role,
        help="let a PostgreSQL role run the server without owning the tables",
        description=(
            "Run as the database's owner, after every db upgrade: grant the existing role ROLE what "
            "the server needs (read and write the study tables, only add to the audit log, own "
            "nothing), then serve with that role in the database URL. See server/storage/roles.py."
        ),
    )
    p.add_argument("role", metavar="ROLE", help="the server's PostgreSQL role (it must exist)")

    # user create
    user_sub = _group(subparsers, "user", help="manage accounts", description="Manage experimenter accounts.")
    p = _command(
        user_sub,
        "create",
        cmd_user_create,
        help="create an account",
        description=(
            "Create an account with role admin, experimenter or analyst. Without --password (or "
            "--password-stdin) a random password is generated and printed once."
        ),
    )
    p.add_argument("--username", required=True, help="3-64 letters, digits or . _ @ -")
    p.add_argument("--role", required=True, choices=["admin", "experimenter", "analyst"], help="the account's role")
    _add_password_options(p)
    p = _command(
        user_sub,
        "password",
        cmd_user_password,
        help="set an account's password",
        description=(
            "Replace an account's password and revoke its login tokens (audited). Without --password "
            "(or --password-stdin) a random password is generated and printed once."
        ),
    )
    p.add_argument("--username", required=True, help="the account")
    _add_password_options(p)
    for action, text in (
        ("disable", "Disable an account: it can no longer log in, and its login tokens are revoked (audited)."),
        ("enable", "Enable a disabled account again (audited)."),
        ("revoke-tokens", "Log an account out everywhere: revoke every login token it holds (audited)."),
    ):
        p = _command(user_sub, action, cmd_user_access, help=text.split(":")[0].split(" (")[0].lower(), description=text)
        p.add_argument("--username", required=True, help="the account")
        p.set_defaults(user_action=action)


# --- helpers ------------------------------------------------------------------------------------


def _add_password_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--password", default=None, help="the password (at least 10 characters)")
    group.add_argument("--password-stdin", action="store_true", help="read the password from standard input")


def _password_of(args: argparse.Namespace) -> tuple[str, bool]:
    """The password the options give, and whether it was generated (then it is printed once)."""
    from server.security import new_password

    if args.password_stdin:
        return sys.stdin.readline().rstrip("\r\n"), False
    if args.password is not None:
        return args.password, False
    return new_password(), True


def _settings(args: argparse.Namespace):
    from server.core.config import get_settings

    return get_settings(
        database_url=getattr(args, "db", None),
        checkpoint_dir=getattr(args, "checkpoint_dir", None),
        public_base_url=getattr(args, "base_url", None),
    )


class _Database:
    """Engine and session of a migrated database; refuses one that is not at the newest revision."""

    def __init__(self, url: str) -> None:
        from server.storage import current_revision, head_revision, make_engine, make_session_factory

        self.engine = make_engine(url)
        revision = current_revision(self.engine)
        if revision != head_revision():
            self.engine.dispose()
            shown = url if "@" not in url else self.engine.url.render_as_string(hide_password=True)
            raise ConfigError(
                f"database {shown!r} is at schema revision {revision or '(none)'}, not {head_revision()}; "
                f"run: teleop-study db upgrade --db {shown}"
            )
        self.session = make_session_factory(self.engine)()

    def __enter__(self):
        return self.session

    def __exit__(self, *exc: object) -> None:
        self.session.close()
        self.engine.dispose()


def _print_json(payload: object) -> None:
    print(json.dumps(payload, indent=None))


# --- commands -----------------------------------------------------------------------------------


def cmd_protocol_validate(args: argparse.Namespace) -> int:
    from server.protocols import cohort_sequence_count, load_protocol

    checkpoint_dir = None
    if args.check_files:
        checkpoint_dir = Path(args.checkpoint_dir) if args.checkpoint_dir else _settings(args).checkpoint_dir
    protocol, _ = load_protocol(args.file, checkpoint_dir=checkpoint_dir)
    seed = protocol.seed if protocol.seed is not None else 0
    cohorts = [
        {
            "name": d.name,
            "site": d.site,
            "blocks": [b.id for b in d.blocks],
            "conditions": sum(len(b.conditions) for b in d.blocks),
            "sequences": cohort_sequence_count(protocol, d.name, seed),
        }
        for d in protocol.designs()
    ]
    comparisons = [c.name for c in protocol.analysis.comparisons] if protocol.analysis is not None else []
    summary = {"file": args.file, "valid": True, "name": protocol.name, "cohorts": cohorts,
               "comparisons": comparisons, "checkpoints_checked": checkpoint_dir is not None}
    if args.json:
        _print_json(summary)
    else:
        print(f"ok: {args.file} is a valid protocol {protocol.name!r}")
        for c in cohorts:
            site = f" at site {c['site']}" if c["site"] else ""
            print(f"  cohort {c['name']}{site}: blocks {', '.join(c['blocks'])}; "
                  f"{c['conditions']} conditions; {c['sequences']} counterbalancing sequences")
        if comparisons:
            print(f"  analysis: {len(comparisons)} comparison(s): {', '.join(comparisons)}")
        if checkpoint_dir is None:
            print("  (checkpoint files not checked; add --check-files)")
    return 0


def cmd_protocol_schema(args: argparse.Namespace) -> int:
    from server.protocols.json_schema import schema_text

    text = schema_text()
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot write the schema to {args.out!r}: {exc.strerror or exc}") from None
    print(f"wrote the protocol schema to {args.out}")
    return 0


def cmd_study_create(args: argparse.Namespace) -> int:
    from server.protocols import load_protocol
    from server.services import accounts, audit, studies

    settings = _settings(args)
    checkpoint_dir = None if args.no_check_files else settings.checkpoint_dir
    protocol, source = load_protocol(args.file, checkpoint_dir=checkpoint_dir)
    with _Database(settings.resolved_database_url) as db:
        owner = accounts.get_user(db, args.owner) if args.owner is not None else None
        study = studies.create_study(db, protocol, source, actor=audit.cli_actor(), seed=args.seed, name=args.name,
                                     owner=owner)
        payload = {"study_id": study.id, "name": study.name, "seed": study.seed, "protocol_version": 1}
    if args.json:
        _print_json(payload)
    else:
        print(f"created study {payload['study_id']} {payload['name']!r} (seed {payload['seed']}, protocol version 1)")
        if args.owner is None:
            print(f"  no owner: only admins reach it; add one with: teleop-study study member add {payload['name']} "
                  "USERNAME --role owner")
    return 0


def cmd_study_list(args: argparse.Namespace) -> int:
    from server.services import studies

    with _Database(_settings(args).resolved_database_url) as db:
        rows = [
            {"study_id": s.id, "name": s.name, "title": s.title, "enrolment": s.enrolment,
             "participants": studies.participant_count(db, s), "protocol_version": studies.latest_version(db, s).version}
            for s in studies.list_studies(db)
        ]
    if args.json:
        _print_json(rows)
    else:
        if not rows:
            print("no studies")
        for r in rows:
            print(f"{r['study_id']:>4}  {r['name']:<28} {r['enrolment']:<7} {r['participants']:>4} participants  "
                  f"v{r['protocol_version']}  {r['title']}")
    return 0


def cmd_study_show(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from server.protocols import cohort_sequence_count
    from server.services import studies
    from server.storage.tables import Participant

    with _Database(_settings(args).resolved_database_url) as db:
        study = studies.get_study(db, args.study)
        version = studies.latest_version(db, study)
        protocol = studies.version_protocol(version)
        participants = list(db.scalars(select(Participant).where(Participant.study_id == study.id)))
        cohorts = []
        for d in protocol.designs():
            members = [p for p in participants if p.cohort == d.name]
            cohorts.append({
                "name": d.name, "site": d.site, "target_n": d.target_n, "allocated": len(members),
                "completed": sum(p.status == "completed" for p in members),
                "sequences": cohort_sequence_count(protocol, d.name, study.seed),
            })
        payload = {
            "study_id": study.id, "name": study.name, "title": study.title, "seed": study.seed,
            "enrolment": study.enrolment, "protocol_version": version.version, "cohorts": cohorts,
            "blinding_key": [vars(e) for e in studies.blinding_key(protocol)],
        }
    if args.json:
        _print_json(payload)
        return 0
    print(f"study {payload['study_id']} {payload['name']!r}: {payload['title']}")
    print(f"  enrolment {payload['enrolment']}, seed {payload['seed']}, protocol version {payload['protocol_version']}")
    for c in cohorts:
        target = f"/{c['target_n']}" if c["target_n"] else ""
        site = f" (site {c['site']})" if c["site"] else ""
        print(f"  cohort {c['name']}{site}: {c['completed']} completed{target}, {c['allocated']} allocated, "
              f"{c['sequences']} sequences")
    print("  blinding key (label -> condition):")
    for e in payload["blinding_key"]:
        print(f"    {e['cohort']}/{e['block']}: {e['label']} = {e['condition']} (map {e['map']})")
    return 0


def cmd_study_enrolment(args: argparse.Namespace) -> int:
    from server.services import audit, studies

    with _Database(_settings(args).resolved_database_url) as db:
        study = studies.set_enrolment(db, studies.get_study(db, args.study), args.state, actor=audit.cli_actor())
        print(f"study {study.name!r}: enrolment {study.enrolment}")
    return 0


def cmd_study_member(args: argparse.Namespace) -> int:
    from server.services import audit, membership, studies

    with _Database(_settings(args).resolved_database_url) as db:
        study = studies.get_study(db, args.study)
        if args.member_command == "add":
            member = membership.set_member(db, study, username=args.username, role=args.role, actor=audit.cli_actor())
            print(f"{args.username!r} is {member.role} of study {study.name!r}")
        elif args.member_command == "remove":
            membership.remove_member(db, study, username=args.username, actor=audit.cli_actor())
            print(f"{args.username!r} is no longer a member of study {study.name!r}")
        else:
            rows = [{"username": m.user.username, "role": m.role} for m in membership.members(db, study)]
            if args.json:
                _print_json(rows)
            for row in [] if args.json else rows:
                print(f"{row['username']:<32} {row['role']}")
            if not rows and not args.json:
                print(f"study {study.name!r} has no members (only admins reach it)")
    return 0


def cmd_enroll(args: argparse.Namespace) -> int:
    from server.services import audit, enrolment, studies

    settings = _settings(args)
    with _Database(settings.resolved_database_url) as db:
        study = studies.get_study(db, args.study)
        created = enrolment.enroll(db, study, args.n, actor=audit.cli_actor(), base_url=settings.base_url, site=args.site)
    rows = [{"participant": e.participant, "link": e.link, "cohort": e.cohort, "sequence": e.sequence} for e in created]
    if args.json:
        _print_json(rows)
    else:
        for r in rows:
            print(f"{r['participant']}  cohort {r['cohort']:<24} sequence {r['sequence']:>3}  {r['link']}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from server.services import audit, studies
    from server.services.export import export_study

    with _Database(_settings(args).resolved_database_url) as db:
        study = studies.get_study(db, args.study)
        summary = export_study(db, study, args.out, actor=audit.cli_actor())
    payload = {
        "out": str(summary.out_dir), "participants": summary.participants, "trials": summary.trials,
        "survey_items": summary.survey_items, "ticks": summary.ticks,
        "withdrawn_excluded": summary.withdrawn_excluded, "files": sorted(summary.files) + ["manifest.json"],
    }
    if args.json:
        _print_json(payload)
    else:
        print(f"exported study {study.name!r} to {payload['out']}: {payload['participants']} participants, "
              f"{payload['trials']} trials, {payload['survey_items']} survey items, {payload['ticks']} ticks")
        print(f"  files: {', '.join(payload['files'])}")
    return 0


def cmd_db_upgrade(args: argparse.Namespace) -> int:
    from server.storage import head_revision, normalize_url, upgrade

    url = _settings(args).resolved_database_url
    revision = upgrade(url)
    shown = normalize_url(url).render_as_string(hide_password=True)
    print(f"database {shown} is at revision {revision}" + (" (head)" if revision == head_revision() else ""))
    return 0


def cmd_user_access(args: argparse.Namespace) -> int:
    from server.services import accounts, audit

    actor = audit.cli_actor()
    with _Database(_settings(args).resolved_database_url) as db:
        if args.user_action == "revoke-tokens":
            revoked = accounts.revoke_tokens(db, username=args.username, actor=actor)
            print(f"revoked {revoked} login token(s) of {args.username!r}")
        else:
            accounts.set_active(db, username=args.username, active=args.user_action == "enable", actor=actor)
            print(f"account {args.username!r} {args.user_action}d")
    return 0


def cmd_db_grant_app_role(args: argparse.Namespace) -> int:
    from server.storage import make_engine
    from server.storage.roles import grant_app_role

    engine = make_engine(_settings(args).resolved_database_url)
    try:
        for statement in grant_app_role(engine, args.role):
            print(statement)
    finally:
        engine.dispose()
    print(f"role {args.role!r} may now run the server; it cannot change or delete the audit log")
    return 0


def cmd_user_create(args: argparse.Namespace) -> int:
    from server.services import accounts, audit

    password, generated = _password_of(args)
    with _Database(_settings(args).resolved_database_url) as db:
        user = accounts.create_user(db, username=args.username, role=args.role, password=password, actor=audit.cli_actor())
        print(f"created {user.role} account {user.username!r}")
    if generated:
        print(f"password (shown once): {password}")
    return 0


def cmd_user_password(args: argparse.Namespace) -> int:
    from server.services import accounts, audit

    password, generated = _password_of(args)
    with _Database(_settings(args).resolved_database_url) as db:
        accounts.set_password(db, username=args.username, password=password, actor=audit.cli_actor())
        print(f"password of {args.username!r} changed; its login tokens are revoked")
    if generated:
        print(f"password (shown once): {password}")
    return 0
