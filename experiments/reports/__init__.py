"""The prose reports of the large experiment scripts, one module per script: text built
from the rows each script computed (the scripts keep the computation)."""
