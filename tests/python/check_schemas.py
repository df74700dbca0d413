"""Every manifest we ship validates against schemas/manifest.schema.json, and typos are rejected by it too;
the skill taxonomy (manifests/skills.yaml) against schemas/skills.schema.json."""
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
skills = json.loads((repo / "schemas/skills.schema.json").read_text())
jsonschema.Draft202012Validator.check_schema(skills)
taxonomy = yaml.safe_load((repo / "manifests/skills.yaml").read_text())
errors = list(jsonschema.Draft202012Validator(skills).iter_errors(taxonomy))
if errors:
    sys.exit(f"manifests/skills.yaml: {errors[0].message}")
for path in sorted((repo / "manifests").glob("*.yaml")):
    if path.name == "skills.yaml":
        continue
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
print(f"{checked + 1} passed, 0 failed")
