"""File formats that outlive a process: trajectory ``.npz`` files and run directories
(``docs/formats.md``). Imports the declaration layer and the utilities."""
