#!/usr/bin/env bash
# Downloads the paper's Monaco data into <data dir>/monaco, where `host --network monaco` finds it.
#
#   networks/monaco/fetch.sh [DATA_DIR]      (default: $DRMARL_DATA_DIR, else ~/.cache/drmarl/data)
#
# Source: the authors' public repository TravidP/updated_worst_case_MARL (set UPSTREAM_REV to pin
# another commit or branch). The network is GPLv3-derived data (see README.md); it is downloaded to
# your machine and never bundled with drmarl.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
data="${1:-${DRMARL_DATA_DIR:-$HOME/.cache/drmarl/data}}"
dest="$data/monaco"
rev="${UPSTREAM_REV:-main}"
base="https://raw.githubusercontent.com/TravidP/updated_worst_case_MARL/$rev"
groups=(N_to_S S_to_N W_to_E E_to_W NW_to_SE SE_to_NW SW_to_NE NE_to_SW Periphery_to_Center Center_to_Periphery Uniform)

command -v curl >/dev/null || { echo "fetch.sh: curl is needed" >&2; exit 1; }
command -v python3 >/dev/null || { echo "fetch.sh: python3 is needed to tabulate controllers.csv" >&2; exit 1; }

# Download into a private folder and move it into place at the end, so an interrupted download
# never leaves a half-filled monaco/ behind.
tmp="$(mktemp -d "$data/.monaco.XXXXXX" 2>/dev/null || { mkdir -p "$data" && mktemp -d "$data/.monaco.XXXXXX"; })"
trap 'rm -rf "$tmp"' EXIT
get() { # get REMOTE_PATH LOCAL_PATH
    echo "  $1"
    curl -fsSL --retry 3 "$base/$1" -o "$tmp/$2" || { echo "fetch.sh: could not download $base/$1" >&2; exit 1; }
}

echo "downloading from $base"
mkdir -p "$tmp/demand"
get real_net_subnet/data/in/most.net.xml most.net.xml
for g in "${groups[@]}"; do
    get "real_net_subnet/demand_groups/$g.csv" "demand/$g.csv"
done
# Group 12, evaluation only; every CSV that is not a training group is an unseen group.
get real_net_subnet/demand_groups/Real_Life_Monaco.csv demand/unseen_Real_Life_Monaco.csv
get envs/real_net_env.py real_net_env.py
python3 "$here/controllers.py" "$tmp/real_net_env.py" "$tmp/most.net.xml" > "$tmp/controllers.csv"
rm "$tmp/real_net_env.py"

# The files drmarl was checked against (sha256). A mismatch is reported, not fatal: upstream may
# have changed, and results may then differ from docs/results.md.
(cd "$tmp" && sha256sum -c --quiet "$here/SHA256SUMS") || echo "fetch.sh: warning: some files differ from the ones drmarl was checked against (networks/monaco/SHA256SUMS)" >&2

cat > "$tmp/NOTICE.md" <<'NOTE'
most.net.xml: a sub-network of the Monaco SUMO Traffic (MoST) scenario by Lara Codeca and Jérôme
Härri (EURECOM), GNU GPL v3, as cut down by Chu et al. (cts198859/deeprl_signal_control) and by
the paper's authors (TravidP/updated_worst_case_MARL). Cite: L. Codeca, J. Härri, "Monaco SUMO
Traffic (MoST) Scenario: A 3D Mobility Scenario for Cooperative ITS", SUMO User Conference 2018.
demand/*.csv and the phase sets and neighbours in controllers.csv: from
TravidP/updated_worst_case_MARL (MIT licence, inherited from cts198859/deeprl_signal_control).
NOTE

rm -rf "$dest.old"
[ -e "$dest" ] && mv "$dest" "$dest.old"
mv "$tmp" "$dest"
trap - EXIT
rm -rf "$dest.old"
echo "Monaco data in $dest"
