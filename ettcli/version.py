"""The package version (a module of its own, so that any module can import it without a cycle)."""

__version__ = "0.1.0"


def software_versions() -> dict:
    """The software versions every file ett writes records, under the names ETT files use:
    ett's (``ettcli_version``), heyoka's and numpy's. No time: the data generators' files are
    the same bytes for the same case and seed (training and ``validate`` tie weights and maps
    to the data file's SHA-256), so only the files derived from a map add ``created``."""
    import heyoka
    import numpy

    return {"ettcli_version": __version__, "heyoka_version": heyoka.__version__, "numpy_version": numpy.__version__}


def derived_provenance(map_attrs: dict) -> dict:
    """HDF5 attributes that tie a file derived from a map (the Monte Carlo's samples, ``ett
    eval``'s values) to that map and to the software: the map's case name and hash, its creation
    time, its weights' and data files' hashes, and the versions and time of the derived file."""
    import json
    from datetime import datetime, timezone

    def hashes(key):
        v = map_attrs.get(key, {})
        return v if isinstance(v, str) else json.dumps(v, sort_keys=True)

    return {"case_name": str(map_attrs.get("case_name", "")), "case_sha256": str(map_attrs.get("case_sha256", "")),
            "map_created": str(map_attrs.get("created", "")),
            "weights_sha256": hashes("weights_sha256"), "data_sha256": hashes("data_sha256"),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
            **software_versions()}
