"""otsil studio: edit a mesh's silhouette in the browser and watch the mesh follow (paper §4.2).

A local web page for the paper's animation workflow (Fig. 3): drag control
points on the rendered silhouette's outline (a moving-least-squares warp,
:func:`otsil.edit.warp_points`) or cut a region and turn it about a pivot
(:func:`otsil.edit.rotate_region`), then let the mesh follow the edited mask
with :func:`otsil.morph`, frames and IoU streamed to the page as they come.

- :mod:`otsil.studio.session` holds one page's state: the mesh, the camera,
  the original and edited masks, and at most one morph run in a worker thread.
- :mod:`otsil.studio.server` is the HTTP side (the standard library's
  threading server with server-sent events): routing, the origin and Host
  checks, upload limits.

The page (``static/``) is plain HTML, CSS and JavaScript served from the
package: no build step and nothing fetched from the internet.
"""

from otsil.studio.server import StudioServer, make_server, serve
from otsil.studio.session import FollowOptions, Session

__all__ = ["FollowOptions", "Session", "StudioServer", "make_server", "serve"]
