"""The core every stage uses: errors, records, geometry, camera constants, file formats, per-kind profiles,
atomic outputs. It imports nothing else of ssrloc."""
