"""Every manifest we ship validates against schemas/manifest.schema.json, and typos are rejected by it too."""
import json
import pathlib
import sys

import jsonschema
import yaml

repo = pathlib.Path(__file__).resolve().parents[2]
schema = json.loads((repo / "schemas/manifest.schema.json").read_text())
jsonschema.Draft202012Validator.check_schema(schema)
validator = jsonschema.Draft202012Validator(schema)
checked = 0
for path in sorted((repo / "manifests").glob("*.yaml")):
    doc = yaml.safe_load(path.read_text())
    errors = list(validator.iter_errors(doc))
    if errors:
        sys.exit(f"{path}: {errors[0].message}")
    bad = json.loads(json.dumps(doc))
    bad["datasets"][0]["contrl_hz"] = 10
    if validator.is_valid(bad):
        sys.exit(f"{path}: schema accepted an unknown key")
    checked += 1
if checked < 2:
    sys.exit("expected at least two manifests")
print(f"{checked} passed, 0 failed")
