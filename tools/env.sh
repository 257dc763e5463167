# Sourced by the tools: one cargo target dir and profile for every build (tests, the
# binary and the Python wheel), kept outside the clone so that CI reuses it.
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/bge/target}
export BGE_CACHE=${BGE_CACHE:-$HOME/.cache/bge}
BGE_BIN="$CARGO_TARGET_DIR/release/bge"
# One feature set for every build too, so each dependency compiles once: the window tools
# (bge replay / play / edit) are in; BGE_FEATURES= (empty) builds the headless core only.
export BGE_FEATURES=${BGE_FEATURES-window}
