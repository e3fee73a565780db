"""Who is asking: API keys and their hashes, roles, dashboard sessions, the limit on failed authentications.

No web or database code: ``service/storage/keys.py`` stores what :mod:`.credentials` makes, and
``service/api/auth.py`` turns a request into a :class:`~.roles.Principal` with them.
"""
