#!/usr/bin/env python3
"""Check the coordinator's answers against its own API description, as a client
generated from `GET /api/v1/openapi.json` would read them (issue 31).

    check-api-responses.py OPENAPI.json MANIFEST.json

MANIFEST lists what was fetched: [{"route": "/api/v1/sweeps/{id}/map", "file": PATH}, ...]
with `route` the path template of the document and `file` the body of a 200 answer to a
GET. Each body is validated (JSON Schema 2020-12, the dialect of OpenAPI 3.1) against the
route's 200 response schema with the document's components; a route the document lacks,
a response it does not describe as JSON, or a body that does not fit is reported, and
the exit status is 1. Needs the `jsonschema` package (Debian: python3-jsonschema).
"""
import json
import sys

import jsonschema


def main(argv):
    if len(argv) != 3:
        raise SystemExit(__doc__)
    with open(argv[1]) as f:
        doc = json.load(f)
    with open(argv[2]) as f:
        manifest = json.load(f)
    problems = []
    for entry in manifest:
        route = entry["route"]
        op = doc.get("paths", {}).get(route, {}).get("get")
        if op is None:
            problems.append(f"{route}: not in the API description")
            continue
        content = op.get("responses", {}).get("200", {}).get("content", {})
        schema = content.get("application/json", {}).get("schema")
        if schema is None:
            problems.append(f"{route}: its 200 answer is not described as JSON ({sorted(content)})")
            continue
        if schema == {"type": "object"} or schema == {}:
            problems.append(f"{route}: its 200 answer is an untyped object")
            continue
        with open(entry["file"]) as f:
            body = json.load(f)
        root = dict(schema)
        root["components"] = doc.get("components", {})
        validator = jsonschema.Draft202012Validator(root)
        errors = sorted(validator.iter_errors(body), key=lambda e: list(e.absolute_path))
        for e in errors[:5]:
            where = "/".join(str(p) for p in e.absolute_path) or "(the body)"
            problems.append(f"{route}: at {where}: {e.message[:300]}")
    for p in problems:
        print(p)
    print(json.dumps({"checked": len(manifest), "problems": len(problems)}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
