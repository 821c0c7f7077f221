"""The OpenAPI document as the API answers: a request that fails validation gets a ``Problem``
(``server.errors.validation_problem``), so every operation's 422 is documented as one, in place
of FastAPI's ``HTTPValidationError``."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

PROBLEM_REF = "#/components/schemas/Problem"
_FASTAPI_VALIDATION = ("HTTPValidationError", "ValidationError")


def problem_422s(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with each 422 response's body a Problem and FastAPI's validation schemas gone."""
    for operations in spec.get("paths", {}).values():
        for operation in operations.values():
            response = operation.get("responses", {}).get("422")
            if response is None:
                continue
            ref = str(response.get("content", {}).get("application/json", {}).get("schema"))
            if "HTTPValidationError" in ref or not response.get("content"):
                response["content"] = {"application/json": {"schema": {"$ref": PROBLEM_REF}}}
                if response.get("description") == "Validation Error":
                    response["description"] = "the request is invalid (errors lists each field)"
    schemas = spec.get("components", {}).get("schemas", {})
    for name in _FASTAPI_VALIDATION:
        schemas.pop(name, None)
    return spec


def install(app: FastAPI) -> None:
    """Serve ``problem_422s`` of FastAPI's generated document (built once, then cached)."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = problem_422s(generate())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
