"""Files: YAML case -> validated case -> problem (pydantic), and the versioned ETT HDF5 format."""
