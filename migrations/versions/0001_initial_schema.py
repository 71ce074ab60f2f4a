"""Initial schema: accounts, studies and protocol versions, participants, sessions, blocks, trials,
events, tick batches, surveys, step completions and the append-only audit log.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0001'
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


# The audit log is append-only: the database itself refuses UPDATE and DELETE on it.
_SQLITE_AUDIT_TRIGGERS = (
    "CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
    "CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log "
    "BEGIN SELECT RAISE(ABORT, 'audit_log is append-only'); END",
)
_POSTGRES_AUDIT_TRIGGERS = (
    "CREATE FUNCTION audit_log_append_only() RETURNS trigger LANGUAGE plpgsql AS "
    "$$ BEGIN RAISE EXCEPTION 'audit_log is append-only'; END $$",
    "CREATE TRIGGER audit_log_no_update_delete BEFORE UPDATE OR DELETE ON audit_log "
    "FOR EACH ROW EXECUTE FUNCTION audit_log_append_only()",
    "CREATE TRIGGER audit_log_no_truncate BEFORE TRUNCATE ON audit_log "
    "FOR EACH STATEMENT EXECUTE FUNCTION audit_log_append_only()",
)


def _create_audit_triggers() -> None:
    statements = _POSTGRES_AUDIT_TRIGGERS if op.get_bind().dialect.name == "postgresql" else _SQLITE_AUDIT_TRIGGERS
    for statement in statements:
        op.execute(statement)


def _drop_audit_triggers() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER IF EXISTS audit_log_no_truncate ON audit_log")
        op.execute("DROP TRIGGER IF EXISTS audit_log_no_update_delete ON audit_log")
        op.execute("DROP FUNCTION IF EXISTS audit_log_append_only()")
    else:
        op.execute("DROP TRIGGER IF EXISTS audit_log_no_update")
        op.execute("DROP TRIGGER IF EXISTS audit_log_no_delete")


def upgrade() -> None:
    op.create_table('studies',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=64), nullable=False),
    sa.Column('title', sa.String(length=200), nullable=False),
    sa.Column('seed', sa.BigInteger(), nullable=False),
    sa.Column('enrolment', sa.String(length=16), nullable=False),
    sa.Column('participant_count', sa.Integer(), server_default=sa.text('0'), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=False),
    sa.CheckConstraint("enrolment IN ('open', 'paused', 'closed')", name=op.f('ck_studies_enrolment')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_studies')),
    sa.UniqueConstraint('name', name=op.f('uq_studies_name'))
    )
    op.create_table('users',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('username', sa.String(length=64), nullable=False),
    sa.Column('password_hash', sa.String(length=255), nullable=False),
    sa.Column('role', sa.String(length=16), nullable=False),
    sa.Column('is_active', sa.Boolean(), server_default=sa.text('true'), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("role IN ('admin', 'experimenter', 'analyst')", name=op.f('ck_users_role')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_users')),
    sa.UniqueConstraint('username', name=op.f('uq_users_username'))
    )
    op.create_table('audit_log',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('actor', sa.String(length=100), nullable=False),
    sa.Column('action', sa.String(length=64), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=True),
    sa.Column('detail', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_audit_log_study_id_studies')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_audit_log'))
    )
    op.create_index(op.f('ix_audit_log_study_id'), 'audit_log', ['study_id'], unique=False)

    op.create_table('auth_tokens',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('user_id', sa.Integer(), nullable=False),
    sa.Column('token_hash', sa.String(length=64), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('expires_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('revoked_at', sa.DateTime(timezone=True), nullable=True),
    sa.ForeignKeyConstraint(['user_id'], ['users.id'], name=op.f('fk_auth_tokens_user_id_users'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_auth_tokens')),
    sa.UniqueConstraint('token_hash', name=op.f('uq_auth_tokens_token_hash'))
    )
    op.create_index(op.f('ix_auth_tokens_user_id'), 'auth_tokens', ['user_id'], unique=False)

    op.create_table('protocol_versions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.Column('sha256', sa.String(length=64), nullable=False),
    sa.Column('source', sa.Text(), nullable=False),
    sa.Column('protocol', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=False),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_protocol_versions_study_id_studies')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_protocol_versions')),
    sa.UniqueConstraint('study_id', 'version', name=op.f('uq_protocol_versions_study_id_version'))
    )
    op.create_index(op.f('ix_protocol_versions_study_id'), 'protocol_versions', ['study_id'], unique=False)

    op.create_table('participants',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('study_id', sa.Integer(), nullable=False),
    sa.Column('protocol_version_id', sa.Integer(), nullable=False),
    sa.Column('code', sa.String(length=16), nullable=False),
    sa.Column('token_hash', sa.String(length=64), nullable=False),
    sa.Column('cohort', sa.String(length=64), nullable=False),
    sa.Column('site', sa.String(length=64), nullable=True),
    sa.Column('slot', sa.Integer(), nullable=False),
    sa.Column('sequence', sa.Integer(), nullable=False),
    sa.Column('plan', sa.JSON(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('completed_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('last_seen_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("status IN ('enrolled', 'active', 'completed', 'withdrawn')", name=op.f('ck_participants_status')),
    sa.ForeignKeyConstraint(['protocol_version_id'], ['protocol_versions.id'], name=op.f('fk_participants_protocol_version_id_protocol_versions')),
    sa.ForeignKeyConstraint(['study_id'], ['studies.id'], name=op.f('fk_participants_study_id_studies')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_participants')),
    sa.UniqueConstraint('study_id', 'code', name=op.f('uq_participants_study_id_code')),
    sa.UniqueConstraint('study_id', 'cohort', 'slot', name=op.f('uq_participants_study_id_cohort_slot')),
    sa.UniqueConstraint('token_hash', name=op.f('uq_participants_token_hash'))
    )
    op.create_index(op.f('ix_participants_study_id'), 'participants', ['study_id'], unique=False)

    op.create_table('blocks',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('position', sa.Integer(), nullable=False),
    sa.Column('block_key', sa.String(length=64), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('robot', sa.String(length=64), nullable=False),
    sa.Column('condition_order', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_blocks_participant_id_participants')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_blocks')),
    sa.UniqueConstraint('participant_id', 'position', name=op.f('uq_blocks_participant_id_position'))
    )
    op.create_index(op.f('ix_blocks_participant_id'), 'blocks', ['participant_id'], unique=False)

    op.create_table('participant_identities',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('value', sa.String(length=320), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_participant_identities_participant_id_participants'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_participant_identities')),
    sa.UniqueConstraint('participant_id', 'kind', name=op.f('uq_participant_identities_participant_id_kind'))
    )
    op.create_table('sessions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('ended_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('end_reason', sa.String(length=32), nullable=True),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_sessions_participant_id_participants')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_sessions'))
    )
    op.create_index(op.f('ix_sessions_participant_id'), 'sessions', ['participant_id'], unique=False)

    op.create_table('step_completions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('step_key', sa.String(length=64), nullable=False),
    sa.Column('idempotency_key', sa.String(length=64), nullable=False),
    sa.Column('completed_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_step_completions_participant_id_participants')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_step_completions')),
    sa.UniqueConstraint('idempotency_key', name=op.f('uq_step_completions_idempotency_key')),
    sa.UniqueConstraint('participant_id', 'step_key', name=op.f('uq_step_completions_participant_id_step_key'))
    )
    op.create_index(op.f('ix_step_completions_participant_id'), 'step_completions', ['participant_id'], unique=False)

    op.create_table('survey_submissions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('block_id', sa.Integer(), nullable=True),
    sa.Column('step_key', sa.String(length=64), nullable=False),
    sa.Column('idempotency_key', sa.String(length=64), nullable=False),
    sa.Column('instrument', sa.String(length=32), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=True),
    sa.Column('condition', sa.String(length=64), nullable=True),
    sa.Column('submitted_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['block_id'], ['blocks.id'], name=op.f('fk_survey_submissions_block_id_blocks')),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_survey_submissions_participant_id_participants')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_survey_submissions')),
    sa.UniqueConstraint('idempotency_key', name=op.f('uq_survey_submissions_idempotency_key')),
    sa.UniqueConstraint('participant_id', 'step_key', name=op.f('uq_survey_submissions_participant_id_step_key'))
    )
    op.create_index(op.f('ix_survey_submissions_participant_id'), 'survey_submissions', ['participant_id'], unique=False)

    op.create_table('trials',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('participant_id', sa.Integer(), nullable=False),
    sa.Column('block_id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=True),
    sa.Column('step_key', sa.String(length=64), nullable=False),
    sa.Column('attempt', sa.Integer(), nullable=False),
    sa.Column('idempotency_key', sa.String(length=64), nullable=False),
    sa.Column('task', sa.String(length=64), nullable=False),
    sa.Column('robot', sa.String(length=64), nullable=False),
    sa.Column('condition', sa.String(length=64), nullable=False),
    sa.Column('map', sa.String(length=64), nullable=False),
    sa.Column('label', sa.String(length=64), nullable=False),
    sa.Column('phase', sa.String(length=16), nullable=False),
    sa.Column('trial_number', sa.Integer(), nullable=False),
    sa.Column('time_limit_s', sa.Float(), nullable=False),
    sa.Column('n_modes', sa.Integer(), nullable=True),
    sa.Column('control_rate_hz', sa.Float(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('end_reason', sa.String(length=16), nullable=True),
    sa.Column('success', sa.Boolean(), nullable=True),
    sa.Column('outcome', sa.String(length=32), nullable=True),
    sa.Column('duration_s', sa.Float(), nullable=True),
    sa.Column('metrics', sa.JSON(), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('ended_at', sa.DateTime(timezone=True), nullable=True),
    sa.CheckConstraint("phase IN ('practice', 'training', 'test')", name=op.f('ck_trials_phase')),
    sa.CheckConstraint("status IN ('running', 'completed', 'interrupted')", name=op.f('ck_trials_status')),
    sa.ForeignKeyConstraint(['block_id'], ['blocks.id'], name=op.f('fk_trials_block_id_blocks')),
    sa.ForeignKeyConstraint(['participant_id'], ['participants.id'], name=op.f('fk_trials_participant_id_participants')),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_trials_session_id_sessions')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_trials')),
    sa.UniqueConstraint('idempotency_key', name=op.f('uq_trials_idempotency_key')),
    sa.UniqueConstraint('participant_id', 'step_key', 'attempt', name=op.f('uq_trials_participant_id_step_key_attempt'))
    )
    op.create_index(op.f('ix_trials_block_id'), 'trials', ['block_id'], unique=False)
    op.create_index('ix_trials_one_completed_per_step', 'trials', ['participant_id', 'step_key'], unique=True, sqlite_where=sa.text("status = 'completed'"), postgresql_where=sa.text("status = 'completed'"))
    op.create_index(op.f('ix_trials_participant_id'), 'trials', ['participant_id'], unique=False)

    op.create_table('events',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('trial_id', sa.Integer(), nullable=False),
    sa.Column('seq', sa.Integer(), nullable=False),
    sa.Column('t', sa.Float(), nullable=False),
    sa.Column('kind', sa.String(length=32), nullable=False),
    sa.Column('detail', sa.String(length=200), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("kind IN ('trial_start', 'trial_end', 'mode_switch', 'reset_voluntary', 'reset_involuntary', 'subtask')", name=op.f('ck_events_kind')),
    sa.ForeignKeyConstraint(['trial_id'], ['trials.id'], name=op.f('fk_events_trial_id_trials')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_events')),
    sa.UniqueConstraint('trial_id', 'seq', name=op.f('uq_events_trial_id_seq'))
    )
    op.create_index(op.f('ix_events_trial_id'), 'events', ['trial_id'], unique=False)

    op.create_table('survey_responses',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('submission_id', sa.Integer(), nullable=False),
    sa.Column('item', sa.String(length=64), nullable=False),
    sa.Column('score', sa.Float(), nullable=False),
    sa.ForeignKeyConstraint(['submission_id'], ['survey_submissions.id'], name=op.f('fk_survey_responses_submission_id_survey_submissions')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_survey_responses')),
    sa.UniqueConstraint('submission_id', 'item', name=op.f('uq_survey_responses_submission_id_item'))
    )
    op.create_index(op.f('ix_survey_responses_submission_id'), 'survey_responses', ['submission_id'], unique=False)

    op.create_table('tick_batches',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('trial_id', sa.Integer(), nullable=False),
    sa.Column('seq', sa.Integer(), nullable=False),
    sa.Column('t_start', sa.Float(), nullable=False),
    sa.Column('t_end', sa.Float(), nullable=False),
    sa.Column('n_ticks', sa.Integer(), nullable=False),
    sa.Column('columns', sa.JSON(), nullable=False),
    sa.Column('encoding', sa.String(length=16), nullable=False),
    sa.Column('data', sa.LargeBinary(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['trial_id'], ['trials.id'], name=op.f('fk_tick_batches_trial_id_trials')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_tick_batches')),
    sa.UniqueConstraint('trial_id', 'seq', name=op.f('uq_tick_batches_trial_id_seq'))
    )
    op.create_index(op.f('ix_tick_batches_trial_id'), 'tick_batches', ['trial_id'], unique=False)

    _create_audit_triggers()


def downgrade() -> None:
    _drop_audit_triggers()
    op.drop_index(op.f('ix_tick_batches_trial_id'), table_name='tick_batches')
    op.drop_table('tick_batches')
    op.drop_index(op.f('ix_survey_responses_submission_id'), table_name='survey_responses')
    op.drop_table('survey_responses')
    op.drop_index(op.f('ix_events_trial_id'), table_name='events')
    op.drop_table('events')
    op.drop_index(op.f('ix_trials_participant_id'), table_name='trials')
    op.drop_index('ix_trials_one_completed_per_step', table_name='trials', sqlite_where=sa.text("status = 'completed'"), postgresql_where=sa.text("status = 'completed'"))
    op.drop_index(op.f('ix_trials_block_id'), table_name='trials')
    op.drop_table('trials')
    op.drop_index(op.f('ix_survey_submissions_participant_id'), table_name='survey_submissions')
    op.drop_table('survey_submissions')
    op.drop_index(op.f('ix_step_completions_participant_id'), table_name='step_completions')
    op.drop_table('step_completions')
    op.drop_index(op.f('ix_sessions_participant_id'), table_name='sessions')
    op.drop_table('sessions')
    op.drop_table('participant_identities')
    op.drop_index(op.f('ix_blocks_participant_id'), table_name='blocks')
    op.drop_table('blocks')
    op.drop_index(op.f('ix_participants_study_id'), table_name='participants')
    op.drop_table('participants')
    op.drop_index(op.f('ix_protocol_versions_study_id'), table_name='protocol_versions')
    op.drop_table('protocol_versions')
    op.drop_index(op.f('ix_auth_tokens_user_id'), table_name='auth_tokens')
    op.drop_table('auth_tokens')
    op.drop_index(op.f('ix_audit_log_study_id'), table_name='audit_log')
    op.drop_table('audit_log')
    op.drop_table('users')
    op.drop_table('studies')
