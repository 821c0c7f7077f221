"""Class schemas: the built-ins validate, user files load, bad files raise ConfigError."""

from pathlib import Path

import numpy as np
import pytest

from spherelabel.errors import ConfigError, LabelError
from spherelabel.scan import UNLABELLED
from spherelabel.schemas import builtin_schema_names, load_schema


def test_builtins_present_and_valid() -> None:
    assert set(builtin_schema_names()) >= {
        "mangrove3d",
        "forestsemantic",
        "semantic3d",
        "semantickitti_small",
    }
    for name in builtin_schema_names():
        schema = load_schema(name)
        assert schema.names[0] == "Void"


def test_mangrove3d_is_the_papers_schema() -> None:
    schema = load_schema()
    assert schema.name == "mangrove3d"
    assert schema.names == ["Void", "Ground & Water", "Stem", "Canopy", "Roots", "Objects"]
    assert schema.palette().shape == (256, 3)
    assert tuple(schema.palette()[UNLABELLED]) == (128, 128, 128)


def test_forestsemantic_and_semantic3d_classes() -> None:
    fs = load_schema("forestsemantic")
    assert fs.names[1:] == [
        "Ground",
        "Trunk",
        "First-order branch",
        "Higher-order branch",
        "Foliage",
        "Miscellany",
    ]
    assert load_schema("semantic3d").num_classes == 9  # Void + the benchmark's 8 classes


def test_semantickitti_mapping() -> None:
    schema = load_schema("semantickitti_small")
    raw = np.array([0, 10, 40, 50, 70, 71, 80, 99, 1234], dtype=np.uint32)
    mapped = schema.map_source(raw)
    names = [schema.names[i] if i != UNLABELLED else None for i in mapped]
    assert names == [
        None,
        "Vehicle",
        "Ground",
        "Building",
        "Vegetation",
        "Trunk",
        "Pole",
        "Other",
        None,
    ]


def test_check_labels_rejects_ids_outside_schema() -> None:
    schema = load_schema()
    schema.check_labels(np.array([0, 1, 5, UNLABELLED]))
    with pytest.raises(LabelError, match="not in schema"):
        schema.check_labels(np.array([1, 6]))


def test_user_schema_toml_and_yaml(tmp_path: Path) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text(
        'name = "mine"\n[[classes]]\nid = 0\nname = "Void"\ncolor = "#000000"\n'
        '[[classes]]\nid = 1\nname = "Rock"\ncolor = "#AABBCC"\n'
    )
    assert load_schema(toml).classes[1].color == "#aabbcc"
    yml = tmp_path / "mine.yaml"
    yml.write_text(
        "name: mine\nclasses:\n  - {id: 0, name: Void, color: '#000000'}\n"
        "  - {id: 1, name: Rock, color: '#112233'}\n"
    )
    assert load_schema(yml).names == ["Void", "Rock"]


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('name = "x"\n[[classes]]\nid = 0\nname = "Void"\ncolor = "red"\n', "classes"),
        (
            'name = "x"\n[[classes]]\nid = 0\nname="a"\ncolor="#000000"\n'
            '[[classes]]\nid = 2\nname="b"\n'
            'color="#000000"\n',
            "without gaps",
        ),
        ("this is = not [toml", "cannot parse"),
    ],
)
def test_bad_user_schema(tmp_path: Path, body: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=match):
        load_schema(path)


def test_unknown_schema_name() -> None:
    with pytest.raises(ConfigError, match="no class schema named"):
        load_schema("nope")
