"""The service's OpenAPI schema: FastAPI's, made as specific as the service's rules.

- ``algorithm`` of a job spec is one of the registered algorithms, each with
  its own ``params`` and nothing else: each one's type and the range or
  choices its constructor checks (``polsearch.optimizers.parameter_rules``), its default
  and description;
- ``objective`` likewise, one per registered objective (plugins included; the ranges
  and choices of the built-in ones, read off their constructors' checks);
- ``POST /v1/jobs`` links its answer's ``id`` to every ``/v1/jobs/{job_id}``
  operation, so generated clients and stateful fuzzers can follow it;
- every operation's ``security``: a bearer key or the dashboard's session cookie
  (optional for reads unless ``POLSEARCH_PROTECT_READS``), none for the routes open to all;
  ``/docs`` then has its "Authorize" button.

Rules across fields (an ``x0`` as long as the objective's dimension, ``top_directions``
at most ``num_directions``, a hover ``height_m`` above ``min_height_m``) have no JSON
Schema keyword; the service checks them when it builds the job and answers 422 naming
the field.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from polsearch import optimizers
from polsearch.service.api.auth import OPEN_READ_ROUTES, SAFE_METHODS, SESSION_COOKIE, SESSION_ROUTE
from polsearch.service.spec.registry import ObjectiveRegistry, item_type, json_type


def _value_schema(default: Any, description: str) -> dict[str, Any]:
    """The JSON schema of a parameter, from the type of its default (any JSON value when the default is null)."""
    schema: dict[str, Any] = {"description": description} if description else {}
    kind = json_type(default)  # a float's is "number": it takes an integer too
    if kind is None:
        return schema
    if kind == "array":
        items = {"type": item_type(default)} if item_type(default) else {}
        return {**schema, "type": "array", "items": items, "default": default}
    return {**schema, "type": kind, "default": default}


def _with_rule(schema: dict[str, Any], rule: dict[str, Any] | None, nullable: bool = False) -> dict[str, Any]:
    """``schema`` narrowed by the rule the constructor checks (a per-item rule of a list goes to its items).

    ``nullable``: the parameter's default is null, which it accepts besides what the rule allows.
    """
    if not rule:
        return schema
    if nullable:
        rule = {**rule, "type": [rule["type"], "null"], **({"enum": [*rule["enum"], None]} if "enum" in rule else {})}
    if schema.get("type") == "array" and rule.get("type") != "array":
        return {**schema, "items": {**schema.get("items", {}), **rule}}
    return {**schema, **rule}


def _component_name(kind: str, name: str) -> str:
    """``Algorithm_cmaes``, ``Objective_helicopter_hover``: a schema name that generated clients turn into a class."""
    return f"{kind}_" + "".join(c if c.isalnum() else "_" for c in name)


def _variants(entries: list[dict[str, Any]], kind: str, components: dict[str, Any]) -> dict[str, Any]:
    """One component per entry (``{"name": const, "params": its parameters only}``), joined by a discriminator."""
    mapping = {}
    for entry in entries:
        component = _component_name(kind, entry["name"])
        params = {p["name"]: _with_rule(_value_schema(p.get("default"), p.get("description", "")), p.get("schema"),
                                        nullable=p.get("default") is None and not p.get("required"))
                  for p in entry["parameters"]}
        required = [p["name"] for p in entry["parameters"] if p.get("required")]
        components[f"{component}_params"] = {"type": "object", "title": f"{component}_params",
                                              "additionalProperties": False, "properties": params,
                                              **({"required": required} if required else {})}
        components[component] = {
            "type": "object", "title": component, "additionalProperties": False,
            "description": entry.get("summary", ""),
            "required": ["name", *(["params"] if required else [])],
            "properties": {"name": {"type": "string", "enum": [entry["name"]]},
                           "params": {"$ref": f"#/components/schemas/{component}_params"}}}
        mapping[entry["name"]] = f"#/components/schemas/{component}"
    return {"oneOf": [{"$ref": ref} for ref in mapping.values()],
            "discriminator": {"propertyName": "name", "mapping": mapping},
            "description": f"one of the registered {kind.lower()}s (by name), with its parameters"}


_SECURITY_SCHEMES = {
    "bearer": {"type": "http", "scheme": "bearer",
               "description": "an API key ('polsearch keys create', POST /v1/keys) or POLSEARCH_API_TOKEN; needed once "
                              "authentication is on (a token or a key exists)"},
    "session": {"type": "apiKey", "in": "cookie", "name": SESSION_COOKIE,
                "description": "the dashboard's sign-in (POST /v1/session); a change asked with it also needs "
                               "X-CSRF-Token and an Origin of this server"},
}


def _declare_security(schema: dict[str, Any], protect_reads: bool) -> None:
    """Each operation's ``security``: a key or a session, optional for reads unless they are protected; none for
    the routes open to everyone (``service.api.auth.OPEN_READ_ROUTES``, the sign-in)."""
    schema["components"]["securitySchemes"] = _SECURITY_SCHEMES
    keyed = [{"bearer": []}, {"session": []}]
    for path, item in schema["paths"].items():
        for method, operation in item.items():
            safe = method.upper() in SAFE_METHODS
            if path == SESSION_ROUTE or (safe and path in OPEN_READ_ROUTES):
                continue
            operation["security"] = [*keyed, {}] if safe and not protect_reads else keyed


def service_openapi(app: FastAPI, registry: ObjectiveRegistry) -> dict[str, Any]:
    """The schema of ``app`` (built once, then cached on the app)."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        components = schema["components"]["schemas"]
        components["AlgorithmSpec"] = _variants(optimizers.describe(), "Algorithm", components)
        components["ObjectiveSpec"] = _variants(registry.describe(), "Objective", components)
        links = {operation["operationId"]: {"operationId": operation["operationId"],
                                            "parameters": {"job_id": "$response.body#/id"}}
                 for path, item in schema["paths"].items() if "{job_id}" in path
                 for operation in item.values()}
        schema["paths"]["/v1/jobs"]["post"]["responses"]["201"]["links"] = links
        _declare_security(schema, app.state.settings.protect_reads)
        app.openapi_schema = schema
    return app.openapi_schema
