-- name: macros
-- Scalar helpers shared by the state-building queries. No table inputs, no parameters.
CREATE OR REPLACE TEMP MACRO wrap_angle(a) AS
    -- angle folded into [-pi, pi): the shortest signed arc
    a - 2 * pi() * floor((a + pi()) / (2 * pi()));
CREATE OR REPLACE TEMP MACRO frame_xy(dx, dy, c, s) AS
    -- world displacement (dx, dy) seen from a vehicle whose heading has cos c and sin s: [forward, left]
    [c * dx + s * dy, c * dy - s * dx];
