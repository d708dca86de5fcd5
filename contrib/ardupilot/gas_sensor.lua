--[[
gas_sensor.lua -- a serial gas sensor read by ArduPilot and sent to the gasleak agent.

Reads one reading per line from the first serial port set to scripting
(SERIALn_PROTOCOL 28), sends each reading as MAVLink NAMED_VALUE_FLOAT (name GAS_NAME,
the agent's sensor.name) and writes it to the DataFlash log as message GAS
(TimeUS, Val, N) so that `agent localize --measurements FLIGHT.bin` can read it back.

Line protocol (ASCII): the reading in sensor units as a decimal number, optionally
signed, with a fraction and an exponent, surrounded by optional spaces, ending in LF
(CR LF accepted):  "431.7\r\n". An empty line is ignored. Anything else (text, binary
noise, NaN/inf, a line longer than MAX_LINE bytes) is garbage: not sent, counted, and
reported once in a STATUSTEXT. A reading is stamped when its line ends (the autopilot's
clock: NAMED_VALUE_FLOAT.time_boot_ms, GAS.TimeUS).

Set up (then reboot, or give SCR_ENABLE in a defaults file at start):
  SCR_ENABLE 1                  Lua scripting on; this file in the SD card's APM/scripts/
                                (SITL: scripts/ in its working directory)
  SERIALn_PROTOCOL 28           the port the sensor is wired to (n = 1..9)
  SERIALn_BAUD                  ignored by the script: it opens the port at BAUD below
Edit GAS_NAME (10 characters at most) and BAUD below to match the sensor and the agent.
--]]

local GAS_NAME = "CO2"   -- NAMED_VALUE_FLOAT name = the agent's sensor.name
local BAUD = 9600        -- the sensor's baud rate
local PERIOD_MS = 20     -- how often the port is read
local MAX_LINE = 32      -- longer lines are garbage
local MAX_BYTES = 512    -- bytes read per call at most

local MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING = 6, 4

local port = serial:find_serial(0)
if not port then
  gcs:send_text(MAV_SEVERITY_WARNING, "gas_sensor: no SERIALn_PROTOCOL 28 port; not running")
  return
end
port:begin(BAUD)
gcs:send_text(MAV_SEVERITY_INFO, string.format("gas_sensor: %s from scripting serial 0 at %d",
                                                GAS_NAME, BAUD))

local line = ""
local overflow = false
local count = 0     -- readings sent
local garbage = 0   -- lines refused
local warned = false

local function refuse(why)
  garbage = garbage + 1
  if not warned then
    gcs:send_text(MAV_SEVERITY_WARNING, "gas_sensor: garbage line (" .. why .. ") ignored")
    warned = true
  end
end

local function parse(text)
  -- digits, sign, point and exponent only; tonumber() then checks the form
  if not string.find(text, "^%s*[-+]?[%d%.]+[eE]?[-+]?%d*%s*$") then
    return nil
  end
  local v = tonumber(text)
  if v == nil or v ~= v or v == math.huge or v == -math.huge then
    return nil
  end
  return v
end

local function on_line(text)
  text = string.gsub(text, "\r$", "")
  if string.find(text, "^%s*$") then
    return
  end
  local v = parse(text)
  if v == nil then
    refuse("not a number")
    return
  end
  count = count + 1
  gcs:send_named_float(GAS_NAME, v)
  logger:write("GAS", "Val,N", "fI", "--", "--", v, count)
end

local function update()
  local n = port:available():toint()   -- (also what makes SITL accept its TCP client)
  if n > MAX_BYTES then
    n = MAX_BYTES
  end
  for _ = 1, n do
    local b = port:read()
    if b == nil or b < 0 then
      break
    end
    if b == 10 then          -- LF ends a line
      if overflow then
        refuse("too long")
      else
        on_line(line)
      end
      line, overflow = "", false
    elseif not overflow then
      if #line >= MAX_LINE then
        overflow = true
      else
        line = line .. string.char(b)
      end
    end
  end
  return update, PERIOD_MS
end

return update, PERIOD_MS
