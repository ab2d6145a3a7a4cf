"""The ground-station live view in a browser (`tu3-follow gcs ui`).

A small local web server (stdlib `http.server`, no framework, every asset served from this package)
that watches one vehicle over zenoh and lets an operator who unlocked the page with the configured
token start and stop a follow by drawing on the live preview.

- `cli`: the `gcs ui` arguments and run loop (import-light; app/gcs.py calls it).
- `server`: the HTTP routes, GcsUi start/stop, UiConfig.
- `vehicle`: the zenoh side: latest track/status, the preview subscribed only while a page watches,
  liveness and the link epoch, ground-station contact, commands through the vehicle's `cmd` queryable.
- `gate`: checks every command from a page (unlocked, not stale, box inside the frame, vehicle alive)
  before anything is sent to the vehicle.
- `errors`: typed errors of this package.
- `static/`: index.html, app.js, style.css.
"""
