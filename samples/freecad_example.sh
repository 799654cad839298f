#!/usr/bin/env bash
# The Stanford bunny scan -> slanted 20 mm slabs in FreeCAD, headless (no window).
#
#   bash samples/freecad_example.sh [OUT_DIR]          # default: the current folder
#
# Needs FreeCAD's command line (Debian/Ubuntu: apt-get install freecad-python3). It writes
# OUT_DIR/bunny_slabs.step and OUT_DIR/bunny_slabs.FCStd (a group per layer with its contour
# wires and slab solids; open it in FreeCAD), prints one line and exits 0, or prints
# "ThickLayer: error: ..." and exits 1. In the FreeCAD window the same macro asks for the
# cloud (or takes the selected Points object) and shows a dialog instead.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="$(cd "${1:-.}" && pwd)"

export THICKLAYER_CLOUD="$here/bunny.ply"          # 40,263 points, mm
export THICKLAYER_OUT="$out/bunny_slabs.step"
export THICKLAYER_LAYER_HEIGHT=20                  # mm (or THICKLAYER_LAYERS=N)
export THICKLAYER_SIDES=slanted                    # vertical | slanted | curved
export THICKLAYER_UNITS=mm                         # units of the file
export THICKLAYER_AXIS=y                           # the bunny's up is +y
# The macro finds thicklayer at its own ../.. (this repository); elsewhere set
# THICKLAYER_PATH to the folder that holds the thicklayer package.

exec freecadcmd "$here/../cad_plugins/freecad/ThickLayer.FCMacro"
