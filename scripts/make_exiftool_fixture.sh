#!/usr/bin/env bash
# Regenerates crates/io/tests/fixtures/mirafiori_exiftool.json: the EXIF/XMP values exiftool
# reads from the bundled real DJI images, used as the oracle for geoff3d's own reader.
# Needs exiftool (Debian package libimage-exiftool-perl). Run from the repository root.
set -euo pipefail
images="${1:-../shared/data/mirafiori/images}"
exiftool -n -j -FileName -ImageWidth -ImageHeight -GPSLatitude -GPSLongitude -GPSAltitude \
  -XMP-drone-dji:GimbalYawDegree -XMP-drone-dji:GimbalPitchDegree -XMP-drone-dji:GimbalRollDegree \
  -XMP-drone-dji:RelativeAltitude -XMP-drone-dji:AbsoluteAltitude \
  -XMP-drone-dji:CalibratedFocalLength -XMP-drone-dji:CalibratedOpticalCenterX \
  -XMP-drone-dji:CalibratedOpticalCenterY -FocalLength -FocalLengthIn35mmFormat \
  -DateTimeOriginal "$images"/*.JPG > crates/io/tests/fixtures/mirafiori_exiftool.json
