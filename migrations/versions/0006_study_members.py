"""Study membership: who may reach a study, and with which role there.

Backfill of the studies that exist (until now every experimenter could run every study and every
analyst export it), so that nobody loses a study they work on:

* the creator (``studies.created_by`` = ``user:<name>`` of an existing account) becomes its owner;
* every other account that acted on the study (an audit entry ``user:<name>`` with its study id:
  enrolled, exported, changed the protocol, ...) becomes a member with the role its account allows
  (experimenter accounts ``experimenter``, analyst accounts ``analyst``);
* a study whose creator is not an account (created with ``teleop-study study create`` or by
  ``serve``, so its lab is unknown) keeps today's access: every experimenter account becomes an
  owner and every analyst account an analyst member. Owners then remove who does not belong.

Admin accounts are made members only as creators (the owner shown); they reach every study anyway.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_ACCOUNT_ROLE_IN_STUDY = {"experimenter": "experimenter", "analyst": "analyst"}


def upgrade() -> None:
    op.create_table(
        "study_members",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("added_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("role IN ('owner', 'experimenter', 'analyst')", name=op.f("ck_study_members_role")),
        sa.ForeignKeyConstraint(["study_id"], ["studies.id"], name=op.f("fk_study_members_study_id_studies"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["user_id"], ["users.id"], name=op.f("fk_study_members_user_id_users"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study_members")),
        sa.UniqueConstraint("study_id", "user_id", name=op.f("uq_study_members_study_id_user_id")),
    )
    op.create_index(op.f("ix_study_members_study_id"), "study_members", ["study_id"], unique=False)
    op.create_index(op.f("ix_study_members_user_id"), "study_members", ["user_id"], unique=False)
    _backfill(op.get_bind())


def _backfill(connection: sa.Connection) -> None:
    accounts = {name: (user_id, role) for user_id, name, role in connection.execute(
        sa.text("SELECT id, username, role FROM users"))}
    members: dict[tuple[int, int], str] = {}
    for study_id, created_by in connection.execute(sa.text("SELECT id, created_by FROM studies")):
        creator = accounts.get(_account_name(created_by))
        if creator is not None and creator[1] != "analyst":
            members[(study_id, creator[0])] = "owner"
        elif creator is None:  # the lab is unknown: keep today's access
            for user_id, role in accounts.values():
                if role != "admin":
                    members[(study_id, user_id)] = "owner" if role == "experimenter" else "analyst"
    actors = connection.execute(sa.text(
        "SELECT DISTINCT study_id, actor FROM audit_log WHERE study_id IS NOT NULL AND actor LIKE 'user:%'"))
    for study_id, actor in actors:
        account = accounts.get(_account_name(actor))
        if account is not None and account[1] in _ACCOUNT_ROLE_IN_STUDY:
            members.setdefault((study_id, account[0]), _ACCOUNT_ROLE_IN_STUDY[account[1]])
    if members:
        connection.execute(
            sa.text("INSERT INTO study_members (study_id, user_id, role, added_at) "
                    "VALUES (:study_id, :user_id, :role, CURRENT_TIMESTAMP)"),
            [{"study_id": s, "user_id": u, "role": r} for (s, u), r in sorted(members.items())],
        )


def _account_name(actor: str | None) -> str | None:
    """``user:<name>`` → ``<name>``; other actors (``cli:...``, ``serve``) name no account."""
    return actor[len("user:"):] if actor and actor.startswith("user:") else None


def downgrade() -> None:
    op.drop_index(op.f("ix_study_members_user_id"), table_name="study_members")
    op.drop_index(op.f("ix_study_members_study_id"), table_name="study_members")
    op.drop_table("study_members")
