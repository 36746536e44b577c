"""Videos of a corrected policy beside the uncorrected one: `episode` rolls both out from one state
and lays out their frames (`make_video`), `render` draws MuJoCo poses offscreen, `writers` writes
MP4 and GIF files."""
