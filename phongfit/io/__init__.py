"""Files in and out: images (OpenImageIO), colour encodings (colour-science), Wavefront
MTL, and the atomic writes every output goes through.

One idea per module:

* :mod:`.encoding` — sRGB and linear;
* :mod:`.files` — atomic, never half-written files (temporary file + rename; special
  targets such as ``-`` and device nodes written directly);
* :mod:`.images` — images in memory are linear straight RGBA (H, W, 4); formats by
  extension, phongfit's metadata in the header or a sidecar;
* :mod:`.mtl` — one material as ``Ka``/``Kd``/``Ks``/``Ns``/``d``/``Ke``.
"""

from .encoding import quantisation_width as quantisation_width
from .encoding import srgb_decode as srgb_decode
from .encoding import srgb_encode as srgb_encode
from .files import STDOUT as STDOUT
from .files import atomic_write_bytes as atomic_write_bytes
from .files import atomic_write_text as atomic_write_text
from .files import atomic_write_texts as atomic_write_texts
from .files import is_special as is_special
from .files import new_folder_mode as new_folder_mode
from .images import METADATA_ATTRIBUTE as METADATA_ATTRIBUTE
from .images import SIDECAR_SUFFIX as SIDECAR_SUFFIX
from .images import ImageData as ImageData
from .images import read_image as read_image
from .images import read_metadata as read_metadata
from .images import write_image as write_image
from .mtl import MTL_MODEL_COMMENT as MTL_MODEL_COMMENT
from .mtl import mtl_text as mtl_text
from .mtl import read_mtl as read_mtl
from .mtl import read_mtl_model as read_mtl_model
from .mtl import write_mtl as write_mtl
