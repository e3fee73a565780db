"""Studies, the jobs' study and arm, and the scenario seeds of each evaluation.

``studies`` holds one row per study (its normalized spec); each of its jobs
names it in ``jobs.study_id`` and its arm in ``jobs.study_arm``. A study's
jobs are ordinary jobs otherwise. ``evaluations.seeds`` lists the scenario
seed of each return (null in rows written before).

Revision: 0004
Parent: 0003
Created: 2026-12-16 20:00:00
"""

from alembic import op
import sqlalchemy as sa

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('studies',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('spec', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id')
    )
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('study_id', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('study_arm', sa.String(length=100), nullable=True))
        batch_op.create_foreign_key('fk_jobs_study_id', 'studies', ['study_id'], ['id'], ondelete='CASCADE')
        batch_op.create_index('ix_jobs_study_id', ['study_id'], unique=False)
    with op.batch_alter_table('evaluations', schema=None) as batch_op:
        batch_op.add_column(sa.Column('seeds', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('evaluations', schema=None) as batch_op:
        batch_op.drop_column('seeds')
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_index('ix_jobs_study_id')
        batch_op.drop_constraint('fk_jobs_study_id', type_='foreignkey')
        batch_op.drop_column('study_arm')
        batch_op.drop_column('study_id')
    op.drop_table('studies')
