# Sourced by the study scripts whose committed cells were made before every violated update was projected by
# default: EARLIER holds the overrides of that update (PCPO's test on each update), so that their folders resume and a
# fresh run trains the same cells. UPDATE=current empties it: today's defaults.
case "${UPDATE:-earlier}" in
  earlier) EARLIER=(--override pcpo:project_every_violation=False --override grpcpo:project_every_violation=False) ;;
  current) EARLIER=() ;;
  *) echo "UPDATE must be 'earlier' (the default) or 'current', got '$UPDATE'" >&2; exit 2 ;;
esac
