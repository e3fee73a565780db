"""Alembic migrations of the polsearch database (run with ``polsearch db upgrade``)."""
