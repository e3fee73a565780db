"""Runners: one row per job runner process (``polsearch worker`` or ``serve``).

Each runner upserts its row at start and on every heartbeat and sets
``stopped_at`` on a graceful exit; ``GET /v1/workers`` lists the rows whose
heartbeat is younger than the lease. The jobs a runner holds are not stored
here: they are the running jobs whose ``jobs.runner_id`` is the runner's id.

Revision: 0002
Parent: 0001
Created: 2026-12-13 04:58:00
"""

from alembic import op
import sqlalchemy as sa

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('runners',
    sa.Column('id', sa.String(length=200), nullable=False),
    sa.Column('host', sa.String(length=255), nullable=False),
    sa.Column('pid', sa.Integer(), nullable=False),
    sa.Column('backend', sa.String(length=16), nullable=False),
    sa.Column('workers', sa.Integer(), nullable=True),
    sa.Column('started_at', sa.DateTime(), nullable=False),
    sa.Column('last_heartbeat', sa.DateTime(), nullable=False),
    sa.Column('stopped_at', sa.DateTime(), nullable=True),
    sa.PrimaryKeyConstraint('id')
    )
    with op.batch_alter_table('runners', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_runners_last_heartbeat'), ['last_heartbeat'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('runners', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_runners_last_heartbeat'))

    op.drop_table('runners')
