"""Write tests/data/psrcat/psrcat-1.59-subset.db: the entries of the pulsars the tests use,
copied verbatim from ../shared/data/psrcat/psrcat-1.59.db (GPL-3.0, Manchester et al. 2005),
so a fresh clone without ../shared runs those tests.

    python tools/extract_psrcat_subset.py [PATH/TO/psrcat-1.59.db]
"""

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PULSARS = ("J0002+6216", "J0014+4746", "J0437-4715", "J0953+0755", "J1022+1001", "J2222-0137", "J2317+1439")
SEP = "@-----------------------------------------------------------------"


def main(src):
    text = Path(src).read_text()
    parts = text.split(SEP)
    head = parts[0][: parts[0].index("PSRJ")]
    keep = []
    for e in parts:
        m = re.search(r"^PSRJ\s+(\S+)", e, re.M)
        if m and m.group(1) in PULSARS:
            keep.append(e.strip("\n"))
    missing = set(PULSARS) - {re.search(r"^PSRJ\s+(\S+)", e, re.M).group(1) for e in keep}
    if missing:
        raise SystemExit(f"not in {src}: {sorted(missing)}")
    out = ROOT / "tests" / "data" / "psrcat" / "psrcat-1.59-subset.db"
    out.write_text(head + f"\n{SEP}\n".join(keep) + f"\n{SEP}\n")
    print(f"wrote {out}: {len(keep)} pulsars")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "psrcat" / "psrcat-1.59.db")
